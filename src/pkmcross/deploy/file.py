"""The controller file ``controller.pkm``, version 1 (documented in docs/deploy.md).

Little-endian, 8-byte IEEE doubles. A 208-byte header (magic ``PKMCTRL\\0``, version, total
size, robot name, model key, integer options and sizes, scalar settings), the data
(parameters, platform weights, Kp, Kd, torque limit, overconstraint v, the reference rows)
and a CRC-32 (zlib's) of every byte before it. :func:`write` writes it atomically;
:func:`encode` gives the bytes; :func:`decode` reads them back (the Python twin of the C
reader, for tests and tools).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

from pkmcross.core.errors import InputError
from pkmcross.core.io import atomic_path
from pkmcross.deploy.config import ESTIMATORS, LAWS, ControllerData
from pkmcross.model.derive_c import c_key

__all__ = ["VERSION", "MAGIC", "HEADER_BYTES", "encode", "write", "decode", "table_rows",
           "FileError"]

#: the controller file format's version (pkm_open refuses another)
VERSION = 1
#: the 8 bytes a controller file starts with
MAGIC = b"PKMCTRL\0"
#: the fixed header's size in bytes; the arrays follow it, the CRC-32 ends the file
HEADER_BYTES = 208
FORMS = {"eq20": 0, "eq24": 1}
ROW_SCALES = {"paper": 0, "matched": 1}


class FileError(InputError):
    """A controller file that cannot be read: what is wrong with it."""


def table_rows(table) -> np.ndarray:
    """(N, 6 n + 3 nd) rows of a ReferenceTable: qa, qa_dot, qa_ddot, x, x_dot, x_ddot,
    qd, qd_dot, qd_ddot."""
    N = len(table.t)
    cols = [table.qa, table.qa_dot, table.qa_ddot, table.x, table.x_dot, table.x_ddot,
            table.qd, table.qd_dot, table.qd_ddot]
    return np.ascontiguousarray(np.hstack([np.asarray(c, float).reshape(N, -1) for c in cols]))


def encode(d: ControllerData, rate_hz: float, t0: float, rows: np.ndarray) -> bytes:
    """The bytes of a controller file (see the module docstring)."""
    r = d.robot
    n, nd, npar = r.n_dof, r.n_d, len(r.parameter_names)
    rows = np.ascontiguousarray(rows, float)
    ss = 6 * n + 3 * nd
    if rows.ndim != 2 or rows.shape[1] != ss or rows.shape[0] < 1:
        raise InputError(f"reference rows must be (N >= 1, {ss}), got {rows.shape}")
    if not np.all(np.isfinite(rows)):
        raise InputError("the reference holds NaN or Inf")
    name = r.name.encode()
    key = c_key(r).encode()
    if len(name) > 31:
        raise InputError(f"robot name {r.name!r} is longer than 31 bytes")
    lqr = np.zeros((rows.shape[0], 0)) if d.lqr_rows is None else np.asarray(d.lqr_rows, float)
    width = lqr.shape[1]
    if d.law == "crossing":              # its block, once (not per row): width = its length
        lqr = np.asarray(d.crossing, float).reshape(1, -1)
        width = lqr.shape[1]
        if not np.all(np.isfinite(lqr)):
            raise InputError("the crossing law's block holds NaN or Inf")
    if d.law == "lqr":
        if d.lqr_rows is None or lqr.shape[0] != rows.shape[0] or not np.allclose(
                d.lqr_grid, (rate_hz, t0), rtol=1e-12, atol=1e-12):
            raise InputError(f"the LQR's tables are on its own grid {d.lqr_grid} with "
                             f"{lqr.shape[0]} samples; export it at that rate and start "
                             f"(got rate {rate_hz:g} Hz, t0 {t0:g} s, {rows.shape[0]} samples)")
        if not np.all(np.isfinite(lqr)):
            raise InputError("the LQR's tables hold NaN or Inf")
    lim = np.zeros(n) if d.torque_limit is None else np.broadcast_to(d.torque_limit, (n,))
    v = np.zeros(n) if d.v is None else np.asarray(d.v, float).reshape(n)
    data = np.concatenate([np.asarray(d.p, float).reshape(npar), np.asarray(d.W, float).reshape(n),
                           np.asarray(d.Kp, float).reshape(n * n),
                           np.asarray(d.Kd, float).reshape(n * n), lim, v, rows.reshape(-1),
                           lqr.reshape(-1)])
    total = HEADER_BYTES + 8 * data.size + 4
    head = bytearray(HEADER_BYTES)
    struct.pack_into("<8sIIQ32s24s", head, 0, MAGIC, VERSION, 0, total, name, key)
    struct.pack_into("<12i", head, 80, LAWS[d.law], ESTIMATORS[d.estimator],
                     FORMS[d.lpjts_form], ROW_SCALES[d.row_scale], n, nd, npar,
                     int(d.torque_limit is not None), int(d.v is not None), rows.shape[0], ss,
                     width)
    struct.pack_into("<10d", head, 128, float(rate_hz), float(t0), d.eps, d.eps_s, d.eps_p,
                     d.eps_sp, d.eps_dgm, d.rcond, d.coulomb_velocity, float(d.angles))
    body = bytes(head) + data.astype("<f8").tobytes()
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def write(path, d: ControllerData, rate_hz: float, t0: float, rows: np.ndarray):
    """Write the controller file atomically (never left half-written)."""
    data = encode(d, rate_hz, t0, rows)
    with atomic_path(path, keep_suffix=False) as tmp:
        with open(tmp, "xb") as f:
            f.write(data)
    return path


def decode(b: bytes) -> dict:
    """The header fields and arrays of a controller file; FileError naming what is wrong."""
    if len(b) < 16 or b[:8] != MAGIC:
        raise FileError("not a pkmcross controller file (no PKMCTRL magic at its start)")
    ver = struct.unpack_from("<I", b, 8)[0]
    if ver != VERSION:
        raise FileError(f"controller file version {ver}; this pkmcross reads version {VERSION}")
    if len(b) < HEADER_BYTES + 4:
        raise FileError(f"truncated: {len(b)} bytes, shorter than the header")
    total = struct.unpack_from("<Q", b, 16)[0]
    if total != len(b):
        raise FileError(f"truncated: {len(b)} bytes, the header says {total}")
    crc = struct.unpack_from("<I", b, len(b) - 4)[0]
    if crc != zlib.crc32(b[:-4]) & 0xFFFFFFFF:
        raise FileError("corrupted: the checksum does not match")
    _, _, _, _, name, key = struct.unpack_from("<8sIIQ32s24s", b, 0)
    ints = struct.unpack_from("<12i", b, 80)
    dbl = struct.unpack_from("<10d", b, 128)
    n, nd, npar, n_rows, ss = ints[4], ints[5], ints[6], ints[9], ints[10]
    data = np.frombuffer(b, "<f8", offset=HEADER_BYTES, count=(len(b) - HEADER_BYTES - 4) // 8)
    k = 0
    out = {"robot": name.rstrip(b"\0").decode(), "key": key.rstrip(b"\0").decode(),
           "law": ints[0], "estimator": ints[1], "lpjts_form": ints[2], "row_scale": ints[3],
           "n_dof": n, "n_d": nd, "rate": dbl[0], "t0": dbl[1], "angles": int(dbl[9])}
    lw = ints[11]
    crossing = ints[0] == LAWS["crossing"]
    for nm, size in (("p", npar), ("W", n), ("Kp", n * n), ("Kd", n * n), ("torque_limit", n),
                     ("v", n), ("rows", n_rows * ss),
                     ("crossing" if crossing else "lqr_rows", lw if crossing else n_rows * lw)):
        out[nm] = data[k:k + size].copy()
        k += size
    out["rows"] = out["rows"].reshape(n_rows, ss)
    if crossing:
        out["lqr_rows"] = np.zeros((n_rows, 0))
    else:
        out["lqr_rows"] = out["lqr_rows"].reshape(n_rows, lw)
    return out
