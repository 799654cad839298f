"""Building planned slabs: kernel solids (in the time-limited child), meshes, volume checks.

For each slab the child process builds every solid of its plan
(:func:`thicklayer.kernel.occ.spec_solid`), checks it, and sends back the
solids as BRep bytes with their volumes (and, for solids made by booleans,
their BRepMesh tessellation). Solids built directly are tessellated here from
their B-spline sides (:mod:`thicklayer.kernel.mesh`). Then the slab's volume
is compared with the prismatoid estimate ``h/6 (A0 + 4 Am + A1)`` of its
sections: a twisted or inside-out loft can pass the kernel's validity check
but not this.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LoftError
from ..progress import ProgressFn, report
from .mesh import piece_mesh
from .params import BuildParams
from .plan import SlabPlan
from .timeout import KernelProcess


@dataclass
class BuiltSlab:
    """One slab after the kernel: solids (OCCT shapes), volume (mm^3) and a closed mesh."""

    plan: SlabPlan
    shapes: list
    volumes: list[float]
    vertices: np.ndarray
    triangles: np.ndarray

    @property
    def volume(self) -> float:
        return float(sum(self.volumes))


def _direct(spec) -> bool:
    return len(spec.adds) == 1 and not spec.cuts and all(
        p.u_samples is not None for p in [spec.adds[0].outer, *spec.adds[0].holes])


def kernel_job(plan: SlabPlan, params: BuildParams) -> list[tuple[bytes, float, tuple | None]]:
    """Runs in the child: every solid of one slab, as (BRep bytes, volume, mesh or None)."""
    from . import occ

    out = []
    for spec in plan.specs:
        solids = occ.spec_solid(spec, params.sew_tolerance, params.volume_rel_tol, params.volume_abs_tol)
        for s, vol in solids:
            mesh = None if _direct(spec) else occ.tessellate(s, params.mesh_tolerance, params.mesh_angular,
                                                             spec.label)
            out.append((occ.to_bytes(s), vol, mesh))
    return out


def _mesh_volume(v: np.ndarray, f: np.ndarray) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def build_slabs(plans: list[SlabPlan], params: BuildParams, progress: ProgressFn = None) -> list[BuiltSlab]:
    """Kernel solids, meshes and checks for every planned slab (in order)."""
    from . import occ

    built = []
    with KernelProcess(params.kernel_timeout) as kp:
        for n, plan in enumerate(plans):
            where = f"layer {plan.index} (z {plan.z0:g} to {plan.z1:g} mm)"
            answers = kp.call(kernel_job, plan, params, where=where)
            shapes, vols, verts, tris, base = [], [], [], [], 0
            direct = [spec for spec in plan.specs if _direct(spec)]
            k = 0
            for brep, vol, mesh in answers:
                shapes.append(occ.from_bytes(brep))
                vols.append(vol)
                if mesh is None:
                    spec = direct[k]
                    k += 1
                    piece = spec.adds[0]
                    mesh = piece_mesh(piece, [p.u_samples for p in [piece.outer, *piece.holes]],
                                      params.mesh_tolerance)
                    _check_mesh_volume(mesh, vol, piece.label, params)
                verts.append(mesh[0])
                tris.append(mesh[1] + base)
                base += len(mesh[0])
            if not shapes:
                raise LoftError(f"{where}: no solid was built", hint="check the contours of this layer")
            slab = BuiltSlab(plan, shapes, vols, np.vstack(verts), np.vstack(tris))
            check_slab_volume(slab, params, where)
            built.append(slab)
            report(progress, "slabs", n + 1, len(plans))
    return built


def _check_mesh_volume(mesh, vol: float, where: str, params: BuildParams) -> None:
    mv = _mesh_volume(*mesh)
    if abs(mv - vol) > 0.01 * abs(vol) + params.volume_abs_tol:
        raise LoftError(f"{where}: its tessellation encloses {mv:.6g} mm^3 but the solid {vol:.6g} mm^3",
                        hint="try another mesh tolerance")


def check_slab_volume(slab: BuiltSlab, params: BuildParams, where: str) -> None:
    """Slab volume against the prismatoid estimate of its sections (LoftError if off)."""
    v, p = slab.volume, slab.plan.prismatoid
    rel = params.split_volume_rel_tol if slab.plan.topology else params.volume_rel_tol
    low = p - rel * abs(p) - params.volume_abs_tol
    high = np.inf if slab.plan.encloses else p + rel * abs(p) + params.volume_abs_tol
    if not (low <= v <= high):
        raise LoftError(f"{where}: slab volume {v:.6g} mm^3 differs from the prismatoid estimate "
                        f"h/6 (A0 + 4 Am + A1) = {p:.6g} mm^3 of its sections by {100 * (v / p - 1):+.1f} % "
                        "(a twisted or wrongly matched loft)",
                        hint="try sides='slanted', another layer height or z_start")
