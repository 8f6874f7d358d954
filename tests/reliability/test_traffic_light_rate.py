"""Scene JSON ``traffic_lights.interval_s`` is honoured (issue 23, item 4): the same lights at 2 Hz (0.5 s,
NAVSIM's native rate) give the TLC of the 10 Hz form on a red-light fixture; any other rate is refused."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from navsim_drivedpo.common.errors import SceneFormatError
from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring.v2 import score_candidates_v2

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures", "navsim_v2")
NAME = "v2_red_light_stopline"  # TLC 0 on the candidates that cross the red on-route lane connector


def _variant(tmp_path, name, interval, lists):
    with open(os.path.join(FIX, "scenes", NAME + ".json")) as fh:
        d = json.load(fh)
    d["traffic_lights"] = {"interval_s": interval, "red_lane_connector_ids": lists}
    p = tmp_path / f"{name}.json"
    p.write_text(json.dumps(d))
    return str(p)


def test_2hz_lights_give_the_tlc_of_the_10hz_form(tmp_path):
    with open(os.path.join(FIX, "scenes", NAME + ".json")) as fh:
        red10 = json.load(fh)["traffic_lights"]["red_lane_connector_ids"]
    assert len(red10) == 51 and any(red10)
    red2 = [red10[5 * k] for k in range(11)]  # NAVSIM's 2 Hz samples
    held10 = [red10[5 * (t // 5)] for t in range(51)]  # what the v2 scorer reads of the 10 Hz form
    with np.load(os.path.join(FIX, "edge", NAME + ".npz")) as z:
        cands, interval = z["candidates"], float(z["interval"])
    m10 = load_scene_json(_variant(tmp_path, "hz10", 0.1, red10))
    m2 = load_scene_json(_variant(tmp_path, "hz2", 0.5, red2))
    mh = load_scene_json(_variant(tmp_path, "held", 0.1, held10))
    assert [list(x) for x in m2.red_light_lane_connectors] == [list(x) for x in mh.red_light_lane_connectors]
    tlc10 = score_candidates_v2(m10, cands, interval).tlc
    tlc2 = score_candidates_v2(m2, cands, interval).tlc
    assert (tlc10 == 0).sum() > 0  # the fixture has candidates running the red light
    np.testing.assert_array_equal(tlc2, tlc10)
    # read as 10 Hz (what the importer did before: interval_s ignored) the same 11 lists give another TLC
    misread = load_scene_json(_variant(tmp_path, "misread", 0.1, red2))
    assert not np.array_equal(score_candidates_v2(misread, cands, interval).tlc, tlc10)


@pytest.mark.parametrize("interval", [0.25, 0.05, 1.0, 0.0])
def test_other_light_rates_are_refused(tmp_path, interval):
    path = _variant(tmp_path, "bad", interval, [["x"]] * 11)
    with pytest.raises(SceneFormatError, match=r"traffic_lights\.interval_s.*must be 0\.1.*or 0\.5"):
        load_scene_json(path)
