"""The saved-map file: one self-describing, versioned file with no pickle in it.

Layout (little-endian)::

    8 bytes   magic  b"GSLAMMAP"
    4 bytes   format version (uint32)
    8 bytes   header length H (uint64)
    H bytes   header: UTF-8 JSON — map id, creation info, camera, counts, and for every array
              its name, dtype (from a fixed whitelist), shape, offset and length in the payload
    32 bytes  SHA-256 of header + payload
    payload   the arrays' raw bytes, back to back (8-byte aligned)

Reading checks everything before trusting it: magic, version, header size and JSON, dtypes,
shapes against lengths, offsets inside the payload, the checksum, and the arrays' mutual
consistency. Any failure is one ``MapFileError`` naming the file. Files are written atomically
(temporary file, fsync, rename).
"""
from __future__ import annotations

import hashlib
import json
import os
import struct
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import VslamError
from ..fileio import atomic_path

MAGIC = b"GSLAMMAP"
VERSION = 1
_DTYPES = {"uint8", "int32", "int64", "float32", "float64", "bool"}
_MAX_HEADER = 64 << 20


class MapFileError(VslamError):
    """A map file is corrupt, truncated, foreign, or of an unsupported version."""


@dataclass
class MapData:
    """What a map file holds, as plain arrays (see ``pack_map`` / ``unpack_map``)."""
    header: dict
    arrays: dict = field(default_factory=dict)
    version: int = VERSION

    @property
    def map_id(self) -> str:
        return self.header["map_id"]


# ---------------------------------------------------------------------------------------------
def write_map_file(path, header: dict, arrays: dict) -> None:
    header = dict(header)
    specs, chunks, offset = [], [], 0
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        if a.dtype.name not in _DTYPES:
            raise ValueError(f"array {name}: dtype {a.dtype} not allowed in a map file")
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        raw = a.tobytes()
        specs.append(dict(name=name, dtype=a.dtype.name, shape=list(a.shape), offset=offset,
                          nbytes=len(raw)))
        pad = (-len(raw)) % 8
        chunks.append(raw + b"\0" * pad)
        offset += len(raw) + pad
    payload = b"".join(chunks)
    header["arrays"] = specs
    header["payload_bytes"] = len(payload)
    hjson = json.dumps(header, sort_keys=True).encode()
    with atomic_path(Path(path)) as tmp:
        with open(tmp, "wb") as f:
            f.write(MAGIC + struct.pack("<IQ", VERSION, len(hjson)) + hjson)
            f.write(hashlib.sha256(hjson + payload).digest())
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())


def read_map_file(path) -> MapData:
    path = Path(path)
    try:
        with open(path, "rb") as f:  # one buffer; the arrays are views into it (no copies)
            data = bytearray(os.fstat(f.fileno()).st_size)
            f.readinto(data)
    except OSError as e:
        raise MapFileError(f"{path}: cannot read ({e.strerror})") from None
    try:
        return _parse(path, data)
    except MapFileError:
        raise
    except (ValueError, KeyError, TypeError, IndexError, OverflowError, UnicodeDecodeError,
            struct.error, AttributeError, RecursionError, MemoryError) as e:
        raise MapFileError(f"{path}: corrupt map file ({type(e).__name__})") from None


def _parse(path, data: bytes) -> MapData:
    data = memoryview(data)
    if bytes(data[:2]) == b"PK":
        raise MapFileError(f"{path}: map format version 0 (provisional .npz from an early "
                           f"vslam map); this build reads version {VERSION} — map the "
                           f"sequence again")
    if len(data) < 20 or bytes(data[:8]) != MAGIC:
        raise MapFileError(f"{path}: not a GEN-SLAM map file (bad magic)")
    version, hlen = struct.unpack("<IQ", data[8:20])
    if version != VERSION:
        raise MapFileError(f"{path}: map format version {version}; this build reads version "
                           f"{VERSION}")
    if hlen > _MAX_HEADER or 20 + hlen + 32 > len(data):
        raise MapFileError(f"{path}: truncated or corrupt header")
    hjson = bytes(data[20:20 + hlen])
    digest = bytes(data[20 + hlen:20 + hlen + 32])
    payload = data[20 + hlen + 32:]
    h = hashlib.sha256(hjson)
    h.update(payload)
    if h.digest() != digest:
        raise MapFileError(f"{path}: checksum mismatch (the file is corrupt or truncated)")
    header = json.loads(hjson.decode("utf-8"))
    if not isinstance(header, dict) or not isinstance(header.get("arrays"), list):
        raise MapFileError(f"{path}: corrupt header")
    if len(payload) != header.get("payload_bytes"):
        raise MapFileError(f"{path}: truncated (payload {len(payload)} bytes)")
    arrays = {}
    for spec in header["arrays"]:
        name, dt, shape = spec["name"], spec["dtype"], spec["shape"]
        off, nb = int(spec["offset"]), int(spec["nbytes"])
        if dt not in _DTYPES or not isinstance(name, str) or not isinstance(shape, list):
            raise MapFileError(f"{path}: corrupt array table")
        shape = tuple(int(s) for s in shape)
        if any(s < 0 for s in shape) or off < 0 or off + nb > len(payload):
            raise MapFileError(f"{path}: corrupt array table ({name})")
        dtype = np.dtype(dt).newbyteorder("<")
        if int(np.prod(shape, dtype=np.int64)) * dtype.itemsize != nb:
            raise MapFileError(f"{path}: array {name}: shape and size disagree")
        arrays[name] = np.frombuffer(payload[off:off + nb], dtype).reshape(shape)
    return MapData(header, arrays)


# ---------------------------------------------------------------------------------------------
def pack_map(tracker, camera, info: dict | None = None) -> tuple[dict, dict]:
    """(header, arrays) for a tracker's map, its place index and loops."""
    mp, kfs = tracker.map, tracker.map.keyframes
    n = mp.n_points
    cat = (lambda xs, empty: np.concatenate(xs) if xs else empty)
    counts = np.array([len(k.xy) for k in kfs], np.int64)
    cov = [(k.id, o, w) for k in kfs for o, w in k.covisible.items() if o > k.id]
    arrays = dict(
        kf_pose=np.stack([k.T_wc for k in kfs]) if kfs else np.zeros((0, 4, 4)),
        kf_frame=np.array([k.frame for k in kfs], np.int64),
        kf_timestamp=np.array([k.timestamp for k in kfs], np.float64),
        kf_offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        kp_xy=cat([k.xy for k in kfs], np.zeros((0, 2), np.float32)).astype(np.float32),
        kp_octave=cat([k.octave for k in kfs], np.zeros(0, np.int32)).astype(np.int32),
        kp_desc=cat([k.desc for k in kfs], np.zeros((0, 32), np.uint8)),
        kp_ur=cat([k.ur for k in kfs], np.zeros(0, np.float32)).astype(np.float32),
        kp_depth=cat([k.depth for k in kfs], np.zeros(0, np.float32)).astype(np.float32),
        kp_point=cat([k.point_ids for k in kfs], np.zeros(0, np.int64)).astype(np.int64),
        covis=np.array(cov, np.int64).reshape(-1, 3),
        pt_xyz=mp.xyz[:n].copy(), pt_desc=mp.desc[:n].copy(), pt_alive=mp.alive[:n].copy(),
        pt_n_obs=mp.n_obs[:n].astype(np.int32), pt_visible=mp.visible[:n].astype(np.int32),
        pt_found=mp.found[:n].astype(np.int32), pt_first_kf=mp.first_kf[:n].astype(np.int32),
    )
    loops = tracker.loop.loops if tracker.loop is not None else []
    arrays["loop_kf"] = np.array([[lp.query, lp.match] for lp in loops], np.int64).reshape(-1, 2)
    arrays["loop_T"] = (np.stack([lp.T_match_query for lp in loops]) if loops
                        else np.zeros((0, 4, 4)))
    place = tracker.loop.index if tracker.loop is not None else None
    if place is not None and place.voc is not None:
        arrays.update(place.voc.to_arrays())
        arrays["bow_idf"] = place.idf
        vec = place._vec
        arrays["bow_offsets"] = np.concatenate([[0], np.cumsum([len(w) for w, _ in vec])]
                                               ).astype(np.int64)
        arrays["bow_words"] = cat([w for w, _ in vec], np.zeros(0, np.int64)).astype(np.int64)
        arrays["bow_weights"] = cat([v for _, v in vec], np.zeros(0))
        arrays["bow_kf"] = np.array(place.kf_ids, np.int64)
    header = dict(format="gen-slam-map", map_id=uuid.uuid4().hex, created=time.time(),
                  created_iso=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                  camera=camera.to_dict(), keyframes=len(kfs), points=int(mp.alive[:n].sum()),
                  point_slots=int(n), observations=int((arrays["kp_point"] >= 0).sum()),
                  loops=len(loops), **(info or {}))
    return header, arrays


def save_map(path, tracker, camera, info: dict | None = None) -> dict:
    header, arrays = pack_map(tracker, camera, info)
    write_map_file(path, header, arrays)
    return header


def load_map(path) -> MapData:
    """Read and validate a map file (consistency of the arrays included)."""
    md = read_map_file(path)
    a, h = md.arrays, md.header
    need = ("kf_pose", "kf_offsets", "kp_xy", "kp_octave", "kp_desc", "kp_ur", "kp_depth",
            "kp_point", "pt_xyz", "pt_desc", "pt_alive", "covis")
    try:
        missing = [k for k in need if k not in a]
        if missing or "camera" not in h or "map_id" not in h:
            raise MapFileError(f"{path}: incomplete map (missing {', '.join(missing) or 'header'})")
        nk, npt, nkp = len(a["kf_pose"]), len(a["pt_xyz"]), len(a["kp_xy"])
        off = a["kf_offsets"]
        ok = (a["kf_pose"].shape[1:] == (4, 4) and off.shape == (nk + 1,)
              and (nk == 0 or (off[0] == 0 and off[-1] == nkp and np.all(np.diff(off) >= 0)))
              and a["kp_desc"].shape == (nkp, 32) and len(a["kp_octave"]) == nkp
              and len(a["kp_point"]) == nkp and a["pt_desc"].shape == (npt, 32)
              and a["pt_xyz"].shape == (npt, 3) and len(a["pt_alive"]) == npt
              and np.all(a["kp_point"] < npt) and np.all(a["kp_point"] >= -1)
              and a["covis"].shape[1:] == (3,)
              and (a["covis"].size == 0 or (a["covis"][:, :2].min() >= 0
                                            and a["covis"][:, :2].max() < nk))
              and np.all(np.isfinite(a["kf_pose"])) and np.all(np.isfinite(a["pt_xyz"]))
              and h.get("keyframes") == nk)
        if "voc_children" in a:
            ch, cen, wo = a["voc_children"], a["voc_centres"], a["voc_word_of"]
            bo = a["bow_offsets"]
            ok = ok and (ch.ndim == 2 and len(ch) == len(cen) == len(wo) and ch.max() < len(cen)
                         and cen.shape[1:] == (32,) and bo.shape == (len(a["bow_kf"]) + 1,)
                         and bo[-1] == len(a["bow_words"]) == len(a["bow_weights"])
                         and np.all(np.diff(bo) >= 0)
                         and (len(a["bow_words"]) == 0
                              or (a["bow_words"].min() >= 0
                                  and a["bow_words"].max() < len(a["bow_idf"])))
                         and np.all(a["bow_kf"] < nk) and np.all(a["bow_kf"] >= 0))
            # the tree must be a tree: children point forward only (no cycles)
            kids = ch[ch >= 0]
            parents = np.nonzero(ch >= 0)[0]
            ok = ok and bool(np.all(kids > parents))
    except MapFileError:
        raise
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as e:
        raise MapFileError(f"{path}: inconsistent map arrays ({type(e).__name__})") from None
    if not ok:
        raise MapFileError(f"{path}: inconsistent map arrays")
    return md


def unpack_map(md: MapData):
    """A ``vslam.map.Map`` with its keyframes, and a ``PlaceIndex`` (or None), from map data."""
    from ..map import KeyFrame, Map
    from ..place import PlaceIndex, Vocabulary
    a = md.arrays
    npt = len(a["pt_xyz"])
    mp = Map(capacity=max(npt, 16))
    mp.n_points = npt
    mp.xyz[:npt], mp.desc[:npt], mp.alive[:npt] = a["pt_xyz"], a["pt_desc"], a["pt_alive"]
    for name in ("n_obs", "visible", "found", "first_kf"):
        if f"pt_{name}" in a:
            getattr(mp, name)[:npt] = a[f"pt_{name}"]
    off = a["kf_offsets"]
    for k in range(len(a["kf_pose"])):
        s = slice(int(off[k]), int(off[k + 1]))
        mp.keyframes.append(KeyFrame(
            k, int(a["kf_frame"][k]) if "kf_frame" in a else k,
            float(a["kf_timestamp"][k]) if "kf_timestamp" in a else 0.0, a["kf_pose"][k].copy(),
            a["kp_xy"][s], a["kp_octave"][s], a["kp_desc"][s], a["kp_ur"][s], a["kp_depth"][s],
            a["kp_point"][s].copy()))
    for i, j, w in a["covis"].tolist():
        mp.keyframes[i].covisible[j] = w
        mp.keyframes[j].covisible[i] = w
    place = None
    if "voc_children" in a:
        place = PlaceIndex()
        place.voc = Vocabulary.from_arrays(a)
        place.idf = a["bow_idf"]
        place.kf_ids = a["bow_kf"].tolist()
        bo = a["bow_offsets"]
        place._vec = [(a["bow_words"][bo[i]:bo[i + 1]], a["bow_weights"][bo[i]:bo[i + 1]])
                      for i in range(len(place.kf_ids))]
        place.kf_desc = [mp.keyframes[k].desc for k in place.kf_ids]
        place._trained_on = len(place.kf_ids)
    return mp, place
