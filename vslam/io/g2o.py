"""g2o pose-graph files (2D ``VERTEX_SE2``/``EDGE_SE2``, 3D ``VERTEX_SE3:QUAT``/``EDGE_SE3:QUAT``):
read into plain arrays, write back. Poses are 4×4 (3D) or 3×3 (2D) homogeneous matrices.

Information matrices are kept as written: upper triangle in the file's order, which is
(x, y, θ) in 2D and (x, y, z, rx, ry, rz) — translation first — in 3D.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import VslamError
from ..fileio import write_text


class G2oError(VslamError):
    """A g2o file cannot be read (the message names the file and line)."""


@dataclass
class PoseGraph:
    dim: int  # 2 or 3
    ids: list  # vertex ids in first-seen order
    poses: dict  # id -> homogeneous pose (initial guess); may be empty
    edges: list = field(default_factory=list)  # (i, j, relative pose, information matrix)
    fixed: set = field(default_factory=set)

    @property
    def n_edges(self) -> int:
        return len(self.edges)


def _se2(x, y, th):
    c, s = np.cos(th), np.sin(th)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def _se3(xyz, q):
    T = np.eye(4)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError("zero quaternion")
    T[:3, :3] = Rotation.from_quat(np.asarray(q) / n).as_matrix()
    T[:3, 3] = xyz
    return T


def _upper_to_full(vals, n):
    M = np.zeros((n, n))
    M[np.triu_indices(n)] = vals
    return M + np.triu(M, 1).T


def read_g2o(path) -> PoseGraph:
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise G2oError(f"{path}: cannot read ({e})") from None
    dim = None
    ids, poses, edges, fixed = [], {}, [], set()
    seen = set()

    def vertex(i):
        if i not in seen:
            seen.add(i)
            ids.append(i)

    for lineno, line in enumerate(text.splitlines(), 1):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        tag = tok[0]
        want = {"VERTEX_SE2": (5, 2), "EDGE_SE2": (12, 2), "VERTEX_SE3:QUAT": (9, 3),
                "EDGE_SE3:QUAT": (31, 3)}.get(tag)
        if tag == "FIX":
            try:
                fixed.update(int(t) for t in tok[1:])
            except ValueError:
                raise G2oError(f"{path}:{lineno}: FIX needs integer vertex ids") from None
            continue
        if want is None:
            raise G2oError(f"{path}:{lineno}: unsupported record {tag!r} (this reader knows "
                           f"VERTEX_SE2, EDGE_SE2, VERTEX_SE3:QUAT, EDGE_SE3:QUAT, FIX)")
        n_tok, d = want
        if dim is None:
            dim = d
        elif d != dim:
            raise G2oError(f"{path}:{lineno}: {tag} in a {dim}D graph (2D and 3D records mixed)")
        if len(tok) != n_tok:
            raise G2oError(f"{path}:{lineno}: {tag} needs {n_tok - 1} fields, found {len(tok) - 1}")
        try:
            if tag.startswith("VERTEX"):
                i = int(tok[1])
                v = np.array(tok[2:], float)
            else:
                i, j = int(tok[1]), int(tok[2])
                v = np.array(tok[3:], float)
        except ValueError:
            raise G2oError(f"{path}:{lineno}: {tag}: a field is not a number") from None
        if not np.all(np.isfinite(v)):
            raise G2oError(f"{path}:{lineno}: {tag}: non-finite value")
        try:
            if tag == "VERTEX_SE2":
                vertex(i)
                poses[i] = _se2(*v)
            elif tag == "VERTEX_SE3:QUAT":
                vertex(i)
                poses[i] = _se3(v[:3], v[3:7])
            else:
                if i == j:
                    raise ValueError("an edge from a vertex to itself")
                if tag == "EDGE_SE2":
                    Z, info = _se2(*v[:3]), _upper_to_full(v[3:], 3)
                else:
                    Z, info = _se3(v[:3], v[3:7]), _upper_to_full(v[7:], 6)
                if np.linalg.eigvalsh(info).min() <= 0:
                    raise ValueError("information matrix is not positive definite")
                vertex(i)
                vertex(j)
                edges.append((i, j, Z, info))
        except ValueError as e:
            raise G2oError(f"{path}:{lineno}: {tag}: {e}") from None
    if dim is None or not edges:
        raise G2oError(f"{path}: no pose-graph edges found")
    return PoseGraph(dim, ids, poses, edges, fixed)


def _fmt(a):
    return " ".join(f"{x:.9g}" for x in a)


def format_g2o(g: PoseGraph, poses: dict | None = None) -> str:
    poses = g.poses if poses is None else poses
    out = []
    for i in g.ids:
        if i not in poses:
            continue
        T = poses[i]
        if g.dim == 2:
            out.append(f"VERTEX_SE2 {i} {_fmt([T[0, 2], T[1, 2], np.arctan2(T[1, 0], T[0, 0])])}")
        else:
            out.append(f"VERTEX_SE3:QUAT {i} {_fmt(T[:3, 3])} "
                       f"{_fmt(Rotation.from_matrix(T[:3, :3]).as_quat())}")
    for i, j, Z, info in g.edges:
        up = info[np.triu_indices(len(info))]
        if g.dim == 2:
            out.append(f"EDGE_SE2 {i} {j} {_fmt([Z[0, 2], Z[1, 2], np.arctan2(Z[1, 0], Z[0, 0])])}"
                       f" {_fmt(up)}")
        else:
            out.append(f"EDGE_SE3:QUAT {i} {j} {_fmt(Z[:3, 3])} "
                       f"{_fmt(Rotation.from_matrix(Z[:3, :3]).as_quat())} {_fmt(up)}")
    if g.fixed:
        out.append("FIX " + " ".join(str(i) for i in sorted(g.fixed)))
    return "\n".join(out) + "\n"


def write_g2o(path, g: PoseGraph, poses: dict | None = None) -> None:
    write_text(Path(path), format_g2o(g, poses))
