"""Summaries of a scene directory (``drivedpo scenes show``)."""

from __future__ import annotations

import json
import os
from collections import Counter, defaultdict
from typing import Dict, List

from .io import MANIFEST_NAME, list_scene_files, load_scene


def summarize(directory: str) -> List[Dict]:
    """Rows (family, split, count, mean objects, mean MB) from the manifest, or by reading every file."""
    rows: Dict = defaultdict(lambda: {"count": 0, "bytes": 0, "objects": 0})
    if not os.path.isdir(directory):
        why = "no such directory" if not os.path.lexists(directory) else "not a directory"
        raise ValueError(f"{directory}: {why} (expected a scene directory: manifest.json and/or *.scene.npz)")
    mpath = os.path.join(directory, MANIFEST_NAME)
    if not os.path.exists(mpath) and not list_scene_files(directory):
        raise ValueError(f"{directory}: no scene files (*.scene.npz) and no {MANIFEST_NAME}")
    if os.path.exists(mpath):
        from ..common.bounded_io import read_regular_file

        try:
            entries = json.loads(read_regular_file(mpath, 1 << 30).decode("utf-8"))["scenes"]
            if not isinstance(entries, list) or not all(
                isinstance(e, dict) and isinstance(e.get("bytes"), int) and "family" in e and "split" in e
                for e in entries
            ):
                raise TypeError("'scenes' must be a list of {family, split, bytes, ...} entries")
        except (ValueError, KeyError, TypeError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
            why = f"missing key {e}" if isinstance(e, KeyError) else str(e)
            raise ValueError(f"{mpath}: not a valid suite manifest ({why})") from None
        for e in entries:
            r = rows[(e["family"], e["split"])]
            r["count"] += 1
            r["bytes"] += e["bytes"]
            r["objects"] += e.get("objects", 0)
    else:
        for p in list_scene_files(directory):
            rec = load_scene(p, with_sensors=False)
            r = rows[(rec.metric.family or "imported", rec.metric.extra.get("split", "-"))]
            r["count"] += 1
            r["bytes"] += os.path.getsize(p)
            r["objects"] += len(rec.metric.objects)
    return [{"family": f, "split": s, **v} for (f, s), v in sorted(rows.items())]


def format_summary(rows: List[Dict]) -> str:
    sw = max([7] + [len(str(r["split"])) + 1 for r in rows])  # 7 unless a split is longer ("two_stage")
    lines = [f"{'family':<24}{'split':<{sw}}{'scenes':>7}{'objects/scene':>15}{'MB':>9}"]
    tot = Counter()
    for r in rows:
        per_scene = r["objects"] / max(r["count"], 1)
        lines.append(f"{r['family']:<24}{r['split']:<{sw}}{r['count']:>7}{per_scene:>15.1f}{r['bytes'] / 1e6:>9.2f}")
        tot["count"] += r["count"]
        tot["bytes"] += r["bytes"]
        tot["objects"] += r["objects"]
    per_scene = tot["objects"] / max(tot["count"], 1)
    lines.append(f"{'total':<{24 + sw}}{tot['count']:>7}{per_scene:>15.1f}{tot['bytes'] / 1e6:>9.2f}")
    return "\n".join(lines)
