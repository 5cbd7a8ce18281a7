"""References of the 3-D loop: a Fourier path in 3-D and an attitude about a fixed axis.

Position (``[reference]``, kind ``fourier``; Omega = 2 pi / period)::

    p_d(t) = centre + sum_k cos_c[k] cos(k Omega t) + sin_c[k] sin(k Omega t),   c = x, y, z

``reference.rotation`` (deg) turns the whole path about the vertical through its start
p_d(0) (:func:`pack_path`), e.g. to sweep an ellipse's orientation with one key.

Attitude (``[attitude]``): ``level`` (R_d = I) or ``fourier``, R_d = Rot(a, phi(t)) about the
fixed unit axis a, phi a Fourier series (``attitude.cos``, ``attitude.sin``).  About a fixed
axis the body rate is w_d = phi' a, so w_d' = phi'' a and w_d'' = phi''' a exactly.

The kernels read ``RP = [K, Omega, centre(3), 6 K coefficients]`` and
``AT = [kind, a(3), K, Omega, 2 K coefficients]``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._jit import inlined

__all__ = ["pack_path", "pack_attitude", "evaluate_path", "evaluate_phi"]

_COEF = ("cos_x", "sin_x", "cos_y", "sin_y", "cos_z", "sin_z")
P_HEAD = 5
A_HEAD = 6


def pack_path(section: dict[str, Any]) -> np.ndarray:
    K = max(len(section[c]) for c in _COEF)
    RP = np.zeros(P_HEAD + 6 * K)
    RP[0], RP[1] = K, 2.0 * math.pi / section["period"]
    RP[2:5] = section["centre"]
    for j, c in enumerate(_COEF):
        v = list(section[c]) + [0.0] * (K - len(section[c]))  # a shorter list: low harmonics
        RP[P_HEAD + j:P_HEAD + 6 * K:6] = v
    rot = float(section.get("rotation", 0.0))
    if rot:
        _rotate_about_start(RP, K, math.radians(rot))
    return RP


def _rotate_about_start(RP: np.ndarray, K: int, th: float) -> None:
    """Turn the path by ``th`` about the vertical through its start p_d(0) (in place):
    every harmonic's cos and sin vectors turn by R_z(th), and the centre moves so that
    p_d(0) = centre + sum cos stays (``reference.rotation``: a path family's angle)."""
    c, s = math.cos(th), math.sin(th)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    coef = RP[P_HEAD:P_HEAD + 6 * K].reshape(K, 3, 2)   # [k, (x, y, z), (cos, sin)]
    p0 = RP[2:5] + coef[:, :, 0].sum(axis=0)
    coef[:] = np.einsum("ij,kjl->kil", R, coef)
    RP[2:5] = p0 - coef[:, :, 0].sum(axis=0)


def pack_attitude(section: dict[str, Any]) -> np.ndarray:
    K = max(len(section["cos"]), len(section["sin"]))
    AT = np.zeros(A_HEAD + 2 * K)
    AT[0] = 1.0 if section["kind"] == "fourier" else 0.0
    a = np.asarray(section["axis"], dtype=float)
    AT[1:4] = a / np.linalg.norm(a)
    AT[4], AT[5] = K, 2.0 * math.pi / section["period"]
    for j, c in enumerate(("cos", "sin")):
        v = list(section[c]) + [0.0] * (K - len(section[c]))
        AT[A_HEAD + j:A_HEAD + 2 * K:2] = v
    return AT


def evaluate_path(RP: np.ndarray, t: float) -> np.ndarray:
    """(4, 3): p_d and its first three derivatives at t (Python; the kernels' truth)."""
    out = np.zeros((4, 3))
    out[0] = RP[2:5]
    W = RP[1]
    for k in range(int(RP[0])):
        kw = (k + 1) * W
        c, s = math.cos(kw * t), math.sin(kw * t)
        for col in range(3):
            a = RP[P_HEAD + 6 * k + 2 * col]
            b = RP[P_HEAD + 6 * k + 2 * col + 1]
            out[0, col] += a * c + b * s
            out[1, col] += kw * (b * c - a * s)
            out[2, col] -= kw**2 * (a * c + b * s)
            out[3, col] -= kw**3 * (b * c - a * s)
    return out


def evaluate_phi(AT: np.ndarray, t: float) -> np.ndarray:
    """phi and its first three derivatives at t (zeros when level)."""
    out = np.zeros(4)
    if AT[0] == 0.0:
        return out
    W = AT[5]
    for k in range(int(AT[4])):
        kw = (k + 1) * W
        a, b = AT[A_HEAD + 2 * k], AT[A_HEAD + 2 * k + 1]
        c, s = math.cos(kw * t), math.sin(kw * t)
        out[0] += a * c + b * s
        out[1] += kw * (b * c - a * s)
        out[2] -= kw**2 * (a * c + b * s)
        out[3] -= kw**3 * (b * c - a * s)
    return out


@inlined
def path_at(RP, t, ref):
    """ref[0..3, 0..2] = p_d, p_d', p_d'', p_d''' (one cos and sin per call: the harmonics by
    the angle-addition recurrence)."""
    K = int(RP[0])
    W = RP[1]
    c1 = math.cos(W * t)
    s1 = math.sin(W * t)
    for col in range(3):
        ref[0, col] = RP[2 + col]
        ref[1, col] = 0.0
        ref[2, col] = 0.0
        ref[3, col] = 0.0
    ck = c1
    sk = s1
    for k in range(K):
        kw = (k + 1) * W
        kw2 = kw * kw
        base = P_HEAD + 6 * k
        for col in range(3):
            a = RP[base + 2 * col]
            b = RP[base + 2 * col + 1]
            p = a * ck + b * sk
            q = b * ck - a * sk
            ref[0, col] += p
            ref[1, col] += kw * q
            ref[2, col] -= kw2 * p
            ref[3, col] -= kw2 * kw * q
        cn = ck * c1 - sk * s1
        sk = sk * c1 + ck * s1
        ck = cn


@inlined
def phi_at(AT, t):
    """(phi, phi', phi'', phi''') at t."""
    if AT[0] == 0.0:
        return 0.0, 0.0, 0.0, 0.0
    K = int(AT[4])
    W = AT[5]
    c1 = math.cos(W * t)
    s1 = math.sin(W * t)
    ck = c1
    sk = s1
    f0 = 0.0
    f1 = 0.0
    f2 = 0.0
    f3 = 0.0
    for k in range(K):
        kw = (k + 1) * W
        a = AT[A_HEAD + 2 * k]
        b = AT[A_HEAD + 2 * k + 1]
        p = a * ck + b * sk
        q = b * ck - a * sk
        f0 += p
        f1 += kw * q
        f2 -= kw * kw * p
        f3 -= kw * kw * kw * q
        cn = ck * c1 - sk * s1
        sk = sk * c1 + ck * s1
        ck = cn
    return f0, f1, f2, f3
