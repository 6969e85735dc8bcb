"""High-fidelity check of the reduced granular model: a few hundred MuJoCo spheres poured from the cup.

Optional mode (``pour bench granular``), not used by the closed loop. The cup (the same radius and
height as the world's, walls as 24 boxes) turns slowly about its pour lip; spheres that leave the cup
count as poured. From the run: the bulk density (spheres in the settled pile over its volume), the tilt at which the
first sphere leaves and at which 2 % have left (the pile avalanches over the lip), and the poured mass
against time.

The reduced model (exact tilted-cylinder head, Beverloo with the built-in C and k, the sphere diameter
as grain size, the measured bulk density) is compared twice: its geometric onset (no repose) against the
first sphere out, and, with the repose angle implied by the 2 % onset (onset minus geometric onset; a
direct slope fit of the pile's surface proved too noisy with ten spheres across the cup), its mean
outflow rate along the same tilt trajectory against the particles'.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from sim import flow_laws as fl
from sim.tilted_cylinder import exact_head_over_lip


@dataclass(frozen=True)
class GranularSetup:
    radius_m: float = 0.045
    height_m: float = 0.11
    sphere_radius_m: float = 0.005
    sphere_density: float = 1300.0       # kg/m^3, dried beans
    friction: float = 0.6
    rolling_friction: float = 0.002      # m: keeps spheres from rolling like ball bearings (a repose angle)
    layers: int = 7                      # initial grid layers (about half full once settled)
    tilt_rate: float = 0.2               # rad/s
    tilt_max: float = 2.0
    timestep: float = 0.002
    settle_s: float = 1.0
    beverloo_c: float = 0.58
    beverloo_k: float = 1.5


def build_scene(setup: GranularSetup) -> tuple[mujoco.MjModel, int, list[tuple[float, float, float]]]:
    """MuJoCo model of the cup on a hinge at its lip and the spheres on a grid inside it:
    (model, the hinge's qpos address, the spheres' start positions)."""
    spec = mujoco.MjSpec()
    spec.option.timestep = setup.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.solver = mujoco.mjtSolver.mjSOL_CG       # ~15x faster than Newton with ~1000 contacts
    spec.option.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
    spec.option.iterations = 20
    r, h, wall = setup.radius_m, setup.height_m, 0.004
    # Cup frame: origin at the bottom centre, axis +z, pour lip at (0, -r, h). The hinge sits at the lip.
    cup = spec.worldbody.add_body(name="cup", pos=[0.0, -r, h])
    cup.add_joint(name="tilt", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[1.0, 0.0, 0.0])   # + tilt: lip side down
    n_seg = 24
    seg_half = r * math.tan(math.pi / n_seg) + wall
    for k in range(n_seg):
        a = 2 * math.pi * k / n_seg
        c = [(r + wall) * math.cos(a), (r + wall) * math.sin(a) + r, h / 2 - h]
        cup.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[wall, seg_half, h / 2], pos=c,
                     quat=[math.cos(a / 2), 0, 0, math.sin(a / 2)], friction=[setup.friction, 0.005, 0.0001])
    cup.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[r + 2 * wall, r + 2 * wall, wall], pos=[0, r, -h - wall],
                 friction=[setup.friction, 0.005, 0.0001])
    cup.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.001], pos=[0, 0, 0], contype=0, conaffinity=0,
                 mass=0.5)
    # Spheres on a grid inside the cup, a little apart, then dropped and settled.
    rs = setup.sphere_radius_m
    step = 2.05 * rs
    starts = []
    n_side = int((2 * (r - rs)) / step) + 1
    for layer in range(setup.layers):
        for i in range(n_side):
            for j in range(n_side):
                x = -(r - rs) + i * step + (layer % 2) * 0.3 * rs
                y = -(r - rs) + j * step + (layer % 2) * 0.3 * rs
                if x * x + y * y <= (r - 1.2 * rs) ** 2:
                    starts.append((x, y, rs + 0.001 + layer * step))
    for k, (x, y, z) in enumerate(starts):
        b = spec.worldbody.add_body(name=f"g{k}", pos=[x, y, z])
        b.add_freejoint()
        b.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[rs], density=setup.sphere_density, condim=6,
                   friction=[setup.friction, 0.005, setup.rolling_friction])
    model = spec.compile()
    return model, model.joint("tilt").qposadr[0], starts


@dataclass
class GranularRun:
    tilt: np.ndarray            # rad, per sample
    poured_kg: np.ndarray
    t: np.ndarray
    n_spheres: int
    sphere_kg: float
    bulk_density: float
    fill_kg: float


def run(setup: GranularSetup = GranularSetup(), sample_every: int = 10) -> GranularRun:
    """Settle the pile, then tilt at a constant rate and record what has left the cup."""
    model, qadr, starts = build_scene(setup)
    data = mujoco.MjData(model)
    n = len(starts)
    sphere_kg = float(model.body_mass[model.body("g0").id])
    r, h, rs = setup.radius_m, setup.height_m, setup.sphere_radius_m
    ids = np.array([model.body(f"g{k}").id for k in range(n)])
    dof = model.joint("tilt").dofadr[0]
    for _ in range(int(setup.settle_s / setup.timestep)):
        data.qpos[qadr], data.qvel[dof] = 0.0, 0.0          # the cup is held upright (driven kinematically)
        mujoco.mj_step(model, data)
    pos = data.xpos[ids]
    inside = _in_cup(pos, 0.0, r, h, rs)
    top = np.sort(pos[inside, 2])[-max(8, inside.sum() // 10):].mean() + rs
    bulk = inside.sum() * sphere_kg / (math.pi * r * r * top)
    ts, tilts, poured = [], [], []
    t, tilt = 0.0, 0.0
    while tilt < setup.tilt_max:
        tilt = min(setup.tilt_max, tilt + setup.tilt_rate * setup.timestep)
        data.qpos[qadr] = tilt
        data.qvel[dof] = setup.tilt_rate
        mujoco.mj_step(model, data)
        t += setup.timestep
        if int(round(t / setup.timestep)) % sample_every == 0:
            pos = data.xpos[ids]
            out = ~_in_cup(pos, tilt, r, h, rs)
            ts.append(t)
            tilts.append(tilt)
            poured.append(out.sum() * sphere_kg)
    return GranularRun(np.array(tilts), np.array(poured), np.array(ts), n, sphere_kg, bulk, inside.sum() * sphere_kg)


def _to_cup(pos: np.ndarray, tilt: float, r: float, h: float) -> np.ndarray:
    """World positions -> cup frame (origin at the bottom centre): undo the rotation about the lip."""
    lip = np.array([0.0, -r, h])
    c, s = math.cos(tilt), math.sin(tilt)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])     # the hinge's rotation R_x(tilt)
    return (pos - lip) @ rot + lip                          # rows: R^T (p - lip) + lip


def _in_cup(pos: np.ndarray, tilt: float, r: float, h: float, rs: float) -> np.ndarray:
    p = _to_cup(pos, tilt, r, h)
    return (np.hypot(p[:, 0], p[:, 1]) < r + rs) & (p[:, 2] < h + rs) & (p[:, 2] > -3 * rs)


def reduced_model(res: GranularRun, setup: GranularSetup, repose_rad: float) -> tuple[np.ndarray, float]:
    """Poured mass along the same tilt trajectory from the reduced model (exact head, Beverloo, measured
    bulk density, the given repose), and its onset tilt."""
    d = 2 * setup.sphere_radius_m
    cup_kg, poured, out = res.fill_kg, 0.0, []
    onset = float("nan")
    prev_t = 0.0
    for t, tilt in zip(res.t, res.tilt):
        dt = t - prev_t
        prev_t = t
        head = float(exact_head_over_lip(cup_kg / res.bulk_density, tilt, setup.radius_m, setup.height_m,
                                         repose_rad))
        rate = float(fl.outflow(head, True, res.bulk_density, 0.6, 0.02, setup.beverloo_c, setup.beverloo_k, d))
        if head > 0 and math.isnan(onset):
            onset = float(tilt)
        dm = min(rate * dt, cup_kg)
        cup_kg -= dm
        poured += dm
        out.append(poured)
    return np.array(out), onset


def compare(setup: GranularSetup = GranularSetup()) -> dict:
    """Run the particle check and the reduced model (see the module doc); tilts in degrees, rates in g/s."""
    res = run(setup)
    total = res.n_spheres * res.sphere_kg
    first = float(res.tilt[np.flatnonzero(res.poured_kg > 0)[0]])
    bulk = float(res.tilt[np.flatnonzero(res.poured_kg >= 0.02 * total)[0]])
    _, geometric = reduced_model(res, setup, 0.0)
    implied = bulk - geometric
    model_poured, _ = reduced_model(res, setup, implied)

    # The window in which the particles pour 10 % to 60 % of the settled pile; both rates over it.
    lo, hi = np.searchsorted(res.poured_kg, 0.1 * res.fill_kg), np.searchsorted(res.poured_kg, 0.6 * res.fill_kg)
    hi = min(hi, len(res.t) - 1)
    span = float(res.t[hi] - res.t[lo])

    def mean_rate(poured: np.ndarray) -> float:
        return 1000.0 * float(poured[hi] - poured[lo]) / span

    deg = math.degrees
    return {"spheres": res.n_spheres, "sphere_d_mm": round(2000 * setup.sphere_radius_m, 1),
            "fill_g": round(1000 * float(res.fill_kg), 1), "bulk_density": round(float(res.bulk_density), 1),
            "first_out_deg": round(deg(first), 1), "geometric_onset_deg": round(deg(geometric), 1),
            "avalanche_deg": round(deg(bulk), 1), "implied_repose_deg": round(deg(implied), 1),
            "window_deg": [round(deg(float(res.tilt[lo])), 1), round(deg(float(res.tilt[hi])), 1)],
            "rate_g_s_particles": round(mean_rate(res.poured_kg), 1),
            "rate_g_s_model": round(mean_rate(model_poured), 1),
            "poured_by_end_g": [round(1000 * float(res.poured_kg[-1]), 1), round(1000 * float(model_poured[-1]), 1)]}
