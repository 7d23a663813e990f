"""How well the air forms a target (stats.jsonl, every frame, per target).

inside      fraction of the air's rest volume at phi_shape <= the particle radius
coverage    fraction of the control particles with an air particle within control_spacing
chamfer     between the air particles and samples of the target's surface (m): the mean of the two
            mean nearest distances, and the 95th percentile of all of them
uniformity  coefficient of variation (std / mean) of the air volume fraction at the control particles
All in world units at the frame's placement of the target; None where there is no air.
"""

from __future__ import annotations

import numpy as np


def surface_samples(mesh, spacing: float, seed: int, index: int) -> np.ndarray:
    """Points on the mesh surface, about one per spacing^2 of area (at least 256), from (seed, index)."""
    import trimesh

    count = int(max(256, min(200_000, mesh.area / spacing ** 2)))
    pts, _ = trimesh.sample.sample_surface(mesh, count, seed=int(np.random.SeedSequence([seed, 0x5F, index])
                                                                   .generate_state(1)[0]))
    return np.ascontiguousarray(pts, np.float64)


def target_metrics(target, x: np.ndarray, volume: np.ndarray, t: float, particle_radius: float) -> dict:
    from scipy.spatial import cKDTree

    none = {"inside": None, "coverage": None, "chamfer_mean": None, "chamfer_p95": None, "uniformity": None}
    if len(x) == 0:
        return none
    place = target.animation.at(target.frame_at(t))
    local = place.to_local(x)
    phi_l, _ = target.field.sample(local)
    inside = float(volume[phi_l * place.scale <= particle_radius].sum() / volume.sum())
    ctrl = place.to_world(target.ctrl_local)
    air = cKDTree(x)
    spacing = target.spec["control_spacing"]
    d_ctrl, _ = air.query(ctrl, distance_upper_bound=spacing)
    coverage = float(np.isfinite(d_ctrl).mean()) if len(ctrl) else None
    surf = place.to_world(target.surface_local)
    d_air, _ = cKDTree(surf).query(x)
    d_surf, _ = air.query(surf)
    frac, _ = target.attract.fraction(local, volume, place.scale)
    rho = target.attract.density_at_control(frac)
    mean = float(rho.mean()) if len(rho) else 0.0
    return {"inside": round(inside, 6), "coverage": None if coverage is None else round(coverage, 6),
            "chamfer_mean": round(0.5 * (float(d_air.mean()) + float(d_surf.mean())), 7),
            "chamfer_p95": round(float(np.percentile(np.concatenate([d_air, d_surf]), 95)), 7),
            "uniformity": round(float(rho.std() / mean), 6) if mean > 0 else None}


def _fmt(v) -> str:
    return "-" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v))


def summary_lines(records: list[dict]) -> list[str]:
    """One line per target (its metrics at the last frame it pulled at full weight, else its last frame)
    and per curve (its last frame's figures), from stats.jsonl records."""
    lines = []
    if not records:
        return lines
    names = [t["name"] for t in records[-1].get("targets", [])]
    for i, name in enumerate(names):
        full = [r for r in records if r.get("targets") and r["targets"][i]["weight"] >= 1.0]
        rec = (full or records)[-1]
        m = rec["targets"][i]
        chamfer = "-" if m["chamfer_mean"] is None else f"{1e3 * m['chamfer_mean']:.2f} mm (p95 {1e3 * m['chamfer_p95']:.2f})"
        t90 = "-" if m["t90"] is None else f"{m['t90']:.3g} s"
        lines.append(f"target {name} at frame {rec['frame']}: inside {_fmt(m['inside'])}, coverage "
                     f"{_fmt(m['coverage'])}, chamfer {chamfer}, uniformity {_fmt(m['uniformity'])}, t90 {t90}")
    for c in records[-1].get("curves", []):
        figures = ", ".join(f"{k} {_fmt(v)}" for k, v in c.items() if k != "name")
        lines.append(f"curve {c.get('name')} at frame {records[-1]['frame']}: {figures}")
    return lines
