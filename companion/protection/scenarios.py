"""Seeded random encounter families for the Monte Carlo table and the tests.

Every encounter puts the robot at the origin flying at 3-8 m/s, and each obstacle at a point from
which, flying straight, it would pass the robot at a chosen time (0.5-4 s) and miss distance
(0-1.5 safety radii): about two thirds are threats. Radii: robot 0.5 m, obstacle 0.2-1.0 m,
margin 1.0 m; the contact radius (robot + obstacle) is what scoring counts as a collision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.protection.config import ProtectionConfig
from companion.protection.solver import ObstacleEstimate, decide

FloatArray = NDArray[np.float64]
FAMILIES: tuple[str, ...] = (
    "head-on",
    "crossing",
    "overtaking",
    "above/below",
    "faster",
    "several",
)
SINGLE_FAMILIES = FAMILIES[:5]
ROBOT_RADIUS_M = 0.5
MARGIN_M = 1.0


@dataclass(frozen=True, slots=True)
class Encounters:
    """n encounters of m obstacles each (NED, relative to the robot)."""

    family: str
    p_rel_m: FloatArray  # (n, m, 3)
    v_robot_m_s: FloatArray  # (n, 3)
    v_obstacle_m_s: FloatArray  # (n, m, 3)
    safety_radius_m: FloatArray  # (n, m)
    contact_radius_m: FloatArray  # (n, m)

    @property
    def n(self) -> int:
        return int(self.p_rel_m.shape[0])


def _unit(x: FloatArray) -> FloatArray:
    return np.asarray(x / np.linalg.norm(x, axis=-1, keepdims=True), dtype=np.float64)


def _perturb(d: FloatArray, max_deg: float, rng: np.random.Generator) -> FloatArray:
    """Unit directions within max_deg of d (uniform in angle, random azimuth)."""
    n = d.shape[0]
    ang = np.radians(rng.uniform(0.0, max_deg, n))
    other = _unit(np.cross(d, rng.normal(size=(n, 3))))
    return _unit(np.cos(ang)[:, None] * d + np.sin(ang)[:, None] * other)


def _obstacle_velocity(family: str, v_r: FloatArray, rng: np.random.Generator) -> FloatArray:
    n = v_r.shape[0]
    speed = np.linalg.norm(v_r, axis=1)
    d = _unit(v_r)
    if family == "head-on":
        return np.asarray(
            _perturb(-d, 15.0, rng) * (speed * rng.uniform(0.2, 0.9, n))[:, None], dtype=np.float64
        )
    if family == "crossing":
        side = np.cross(d, np.array([0.0, 0.0, 1.0]))
        side = _unit(side) * rng.choice([-1.0, 1.0], n)[:, None]
        return np.asarray(
            _perturb(side, 20.0, rng) * (speed * rng.uniform(0.2, 0.9, n))[:, None],
            dtype=np.float64,
        )
    if family == "overtaking":
        return np.asarray(
            _perturb(d, 15.0, rng) * (speed * rng.uniform(0.0, 0.6, n))[:, None], dtype=np.float64
        )
    if family == "above/below":
        vert = np.zeros((n, 3))
        vert[:, 2] = rng.choice([-1.0, 1.0], n)
        return np.asarray(
            _perturb(vert, 20.0, rng) * (speed * rng.uniform(0.2, 0.9, n))[:, None],
            dtype=np.float64,
        )
    if family == "faster":
        # half from anywhere at 1.1-2x the robot's speed, half nearly head-on at 1.5-3x (often
        # impossible to clear at the robot's speed)
        ahead = np.asarray(rng.random(n) < 0.5, dtype=np.bool_)
        ratio = np.where(ahead, rng.uniform(1.5, 3.0, n), rng.uniform(1.1, 2.0, n))
        dirs = np.where(ahead[:, None], _perturb(-d, 30.0, rng), _unit(rng.normal(size=(n, 3))))
        return np.asarray(dirs * (speed * ratio)[:, None], dtype=np.float64)
    raise ValueError(f"unknown family {family!r}")


def _place(v_r: FloatArray, v_o: FloatArray, r: FloatArray, rng: np.random.Generator) -> FloatArray:
    n = v_r.shape[0]
    w = v_o - v_r
    t: FloatArray = np.asarray(rng.uniform(0.5, 4.0, n), dtype=np.float64)
    miss: FloatArray = rng.uniform(0.0, 1.5, n) * r
    normal = _unit(np.cross(w, rng.normal(size=(n, 3))))
    p = -w * t[:, None] + miss[:, None] * normal
    # keep the start outside the safety sphere (slow closing speeds): push back along -w
    pn = np.linalg.norm(p, axis=1)
    short = pn < 1.5 * r
    if short.any():
        wn = np.maximum(np.linalg.norm(w[short], axis=1), 1e-6)
        p[short] -= (w[short] / wn[:, None]) * (1.5 * r[short])[:, None]
    return np.asarray(p, dtype=np.float64)


def generate(family: str, n: int, seed: int, obstacles: int = 3) -> Encounters:
    """n encounters of a family; ``several`` mixes ``obstacles`` single-family obstacles."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(3.0, 8.0, n)
    az = rng.uniform(0.0, 2.0 * math.pi, n)
    el = np.radians(rng.uniform(-10.0, 10.0, n))
    v_r = np.stack([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), -np.sin(el)], axis=1)
    v_r *= speed[:, None]
    m = obstacles if family == "several" else 1
    ps, vos, rs, cs = [], [], [], []
    for j in range(m):
        fam = family
        if family == "several":
            fam = str(rng.choice(SINGLE_FAMILIES[:4])) if j else "head-on"
        contact = ROBOT_RADIUS_M + rng.uniform(0.2, 1.0, n)
        safety = contact + MARGIN_M
        v_o = _obstacle_velocity(fam, v_r, rng)
        ps.append(_place(v_r, v_o, safety, rng))
        vos.append(v_o)
        rs.append(safety)
        cs.append(contact)
    return Encounters(
        family=family,
        p_rel_m=np.stack(ps, axis=1),
        v_robot_m_s=v_r,
        v_obstacle_m_s=np.stack(vos, axis=1),
        safety_radius_m=np.stack(rs, axis=1),
        contact_radius_m=np.stack(cs, axis=1),
    )


def ten_obstacle_encounters(
    n: int,
    seed: int,
    config: ProtectionConfig,
    *,
    radius_offset_m: float = 0.0,
    filler_range_m: tuple[float, float] = (5.0, 25.0),
    filler_radius_m: tuple[float, float] = (1.0, 2.5),
) -> list[tuple[FloatArray, list[ObstacleEstimate]]]:
    """The daemon's case: ten tracked obstacles, 1-3 of them threats (for tests and benchmarks).

    The threats come from the 'several' family (their safety radii plus ``radius_offset_m``);
    the others are placed ``filler_range_m`` away in random directions, moving at up to 0.9x the
    robot's speed, with radii drawn from ``filler_radius_m``, kept only if they are no threat.
    The obstacles are shuffled. Seeded: the same arguments give the same encounters.
    """
    rng = np.random.default_rng(seed)
    enc = generate("several", 4 * n, seed)
    out: list[tuple[FloatArray, list[ObstacleEstimate]]] = []
    for i in range(enc.n):
        if len(out) == n:
            break
        v_r = enc.v_robot_m_s[i]
        obs = [
            ObstacleEstimate(enc.p_rel_m[i, j], enc.v_obstacle_m_s[i, j],
                             float(enc.safety_radius_m[i, j]) + radius_offset_m)
            for j in range(enc.p_rel_m.shape[1])
        ]  # fmt: skip
        threats = [ob for ob in obs if decide(v_r, [ob], None, config).threat]
        if not threats:
            continue
        keep = threats[: int(rng.integers(1, len(threats) + 1))]
        speed = float(np.linalg.norm(v_r))
        while len(keep) < 10:
            u = rng.normal(size=3)
            p = u / np.linalg.norm(u) * rng.uniform(*filler_range_m)
            vo = rng.normal(size=3)
            vo *= rng.uniform(0.0, 0.9) * speed / np.linalg.norm(vo)
            ob = ObstacleEstimate(p, vo, float(rng.uniform(*filler_radius_m)))
            if not decide(v_r, [ob], None, config).threat:
                keep.append(ob)
        out.append((v_r, [keep[k] for k in rng.permutation(10)]))
    return out


def ten_obstacle_sequences(
    n: int,
    steps: int,
    seed: int,
    config: ProtectionConfig,
    *,
    dt_s: float = 1.0 / 75.0,
    radius_offset_m: float = 0.0,
    filler_range_m: tuple[float, float] = (5.0, 25.0),
    filler_radius_m: tuple[float, float] = (1.0, 2.5),
) -> list[list[tuple[FloatArray, list[ObstacleEstimate]]]]:
    """n scan sequences (``steps`` scans ``dt_s`` apart) of :func:`ten_obstacle_encounters`.

    Each encounter is flown forward open loop (the robot keeps its velocity, every obstacle its
    own): the scene a solver sees at 75 scans/s while a threat closes. Track ids are the
    obstacles' indices, so a solver can tell that the threats stayed the same.
    """
    cases = ten_obstacle_encounters(
        n,
        seed,
        config,
        radius_offset_m=radius_offset_m,
        filler_range_m=filler_range_m,
        filler_radius_m=filler_radius_m,
    )
    out: list[list[tuple[FloatArray, list[ObstacleEstimate]]]] = []
    for v_r, obs in cases:
        seq = []
        for k in range(steps):
            t = k * dt_s
            seq.append(
                (
                    v_r,
                    [
                        ObstacleEstimate(
                            np.asarray(ob.p_rel_ned_m + (ob.v_obstacle_ned_m_s - v_r) * t),
                            ob.v_obstacle_ned_m_s,
                            ob.radius_m,
                            j,
                        )
                        for j, ob in enumerate(obs)
                    ],
                )
            )
        out.append(seq)
    return out
