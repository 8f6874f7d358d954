"""Hostile scene archives for the bounded-read tests: a real 4 GB zero member in a ~25 MB ``.npz``, built in
well under a second (a fixed-Huffman deflate stream of 'copy 258 bytes at distance 1' codes is periodic, so it
is assembled from one 13-byte period; the CRC of the zeros comes from the GF(2) 'append a zero byte' operator,
not from 4 GB of data)."""

from __future__ import annotations

import zipfile
import zlib
from typing import Iterable, Tuple

import numpy as np


def _apply(mat, v):
    out, i = 0, 0
    while v:
        if v & 1:
            out ^= mat[i]
        v >>= 1
        i += 1
    return out


def crc32_of_zeros(crc: int, n: int) -> int:
    """``zlib.crc32(bytes(n), crc)`` without the bytes."""
    mat = [0xEDB88320] + [1 << i for i in range(31)]  # the register after one zero bit
    for _ in range(3):
        mat = [_apply(mat, c) for c in mat]  # one zero byte = 8 bits
    s = crc ^ 0xFFFFFFFF
    while n:
        if n & 1:
            s = _apply(mat, s)
        n >>= 1
        if n:
            mat = [_apply(mat, c) for c in mat]
    return s ^ 0xFFFFFFFF


class _Bits:
    def __init__(self):
        self.acc, self.n, self.out = 0, 0, bytearray()

    def put(self, value: int, nbits: int) -> None:  # value bits, least significant first
        self.acc |= value << self.n
        self.n += nbits
        while self.n >= 8:
            self.out.append(self.acc & 0xFF)
            self.acc >>= 8
            self.n -= 8

    def code(self, code: int, nbits: int) -> None:  # a Huffman code, most significant bit first
        self.put(int(format(code, f"0{nbits}b")[::-1], 2), nbits)

    def literal(self, v: int) -> None:  # fixed Huffman literal codes (RFC 1951, 3.2.6)
        self.code(0x30 + v, 8) if v < 144 else self.code(0x190 + v - 144, 9)

    def bytes(self) -> bytes:
        return bytes(self.out) + (bytes([self.acc & 0xFF]) if self.n else b"")


def _stream(prefix: bytes, units: int) -> bytes:
    b = _Bits()
    b.put(1, 1)  # BFINAL
    b.put(1, 2)  # BTYPE 01: fixed Huffman
    for v in prefix:
        b.literal(v)
    b.literal(0)
    for _ in range(units):
        b.code(0xC5, 8)  # length code 285: 258 bytes
        b.code(0, 5)  # distance code 0: distance 1
    b.code(0, 7)  # end of block
    return b.bytes()


def deflate_prefix_then_zeros(prefix: bytes, units: int) -> Tuple[bytes, int, int]:
    """Raw deflate data of ``prefix`` + ``1 + 258 * units`` zero bytes, its uncompressed size and CRC-32."""
    start = (3 + sum(8 if v < 144 else 9 for v in prefix) + 8 + 7) // 8  # first byte wholly inside the copies
    periods = max(units // 8 - 2, 0)  # 8 copies = 104 bits = 13 bytes
    head = _stream(prefix, 16)
    data = head[:start] + head[start : start + 13] * periods + _stream(prefix, units - 8 * periods)[start:]
    size = len(prefix) + 1 + 258 * units
    return data, size, crc32_of_zeros(zlib.crc32(prefix), size - len(prefix))


def npy_header(shape, dtype) -> bytes:
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False, "shape": shape}
    )
    return buf.getvalue()


def write_zip(path: str, members: Iterable[Tuple[str, bytes]], raw_name: str, raw: Tuple[bytes, int, int]) -> None:
    """A zip of ``members`` (deflated normally) plus ``raw_name`` holding the given raw deflate data."""
    data, size, crc = raw
    with zipfile.ZipFile(path, "w", allowZip64=True) as zf:
        for name, payload in members:
            zf.writestr(name, payload, compress_type=zipfile.ZIP_DEFLATED)
        info = zipfile.ZipInfo(raw_name, date_time=(2020, 1, 1, 0, 0, 0))
        info.compress_type = zipfile.ZIP_DEFLATED
        info.file_size, info.compress_size, info.CRC = size, len(data), crc
        info.header_offset = zf.fp.tell()
        zf.fp.write(info.FileHeader(zip64=True))
        zf.fp.write(data)
        zf.start_dir = zf.fp.tell()
        zf.filelist.append(info)
        zf.NameToInfo[raw_name] = info
        zf._didModify = True


def zero_bomb_scene(src: str, dst: str, member: str = "map_coords", gigabytes: float = 4.0) -> int:
    """Copy scene file ``src`` to ``dst`` with ``member`` replaced by ~``gigabytes`` GB of zeros (uint8, its npy
    header consistent with the zip header). Returns the member's uncompressed size."""
    units = int(gigabytes * 1e9) // 258
    n = 1 + 258 * units
    with zipfile.ZipFile(src) as zf:
        others = [(i.filename, zf.read(i)) for i in zf.infolist() if i.filename != member + ".npy"]
    hdr = npy_header((n,), np.uint8)
    raw = deflate_prefix_then_zeros(hdr, units)
    write_zip(dst, others, member + ".npy", raw)
    return raw[1]
