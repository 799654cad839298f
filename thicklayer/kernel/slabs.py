"""Building planned slabs: kernel solids (in the time-limited child), meshes, volume checks.

For each slab the child process builds every solid of its plan
(:func:`thicklayer.kernel.occ.spec_solid`), checks it, and sends back the
solids as BRep bytes with their volumes. The meshes are made here, from the
same B-spline sides (:mod:`thicklayer.kernel.mesh`), and their volumes are
checked against the kernel's. Then the slab's volume is compared with the
prismatoid estimate ``h/6 (A0 + 4 Am + A1)`` of its sections: a twisted or
wrongly matched loft can pass the kernel's validity check but not this.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LoftError
from ..planning.params import BuildParams
from ..planning.patches import retry_hint
from ..progress import ProgressFn, report
from .mesh import spec_mesh
from .plan import SlabPlan
from .timeout import KernelProcess
from .union import mesh_volume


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


#: A fused solid (:class:`.plan.FusedSpec`) must enclose its mesh union's volume this closely
#: (relative, plus ``volume_abs_tol``): both are the same pieces, one exact, one tessellated to
#: ``mesh_tolerance`` (measured 1e-5 apart on tests/test_build.py's hourglass with a bump).
FUSE_REL_TOL = 0.002


def kernel_job(plan: SlabPlan, params: BuildParams) -> list[tuple[list[tuple[bytes, float]], str | None]]:
    """Runs in the child: per solid spec of one slab, its solids as (BRep bytes, volume), and, for a
    fused spec whose fuse failed its checks, why (its solids are then those of ``spec.alone``)."""
    from . import occ

    def solids(spec):
        return [(occ.to_bytes(s), v) for s, v in occ.spec_solid(spec, params.sew_tolerance, params.volume_rel_tol,
                                                                  params.volume_abs_tol, params.fuse_splits)]

    out = []
    for spec in plan.specs:
        if not getattr(spec, "fuse_overlapping", False):
            out.append((solids(spec), None))
            continue
        try:
            got = solids(spec)
            mv = mesh_volume(*spec_mesh(spec, params.mesh_tolerance))
            v = got[0][1]
            if abs(v - mv) > FUSE_REL_TOL * abs(mv) + params.volume_abs_tol:
                raise LoftError(f"the fused solid holds {v:.6g} mm^3, the union of its meshes {mv:.6g} mm^3")
            out.append((got, None))
        except LoftError as e:
            out.append((solids(spec.alone), str(e)))
    return out


def slab_mesh(plan: SlabPlan, tolerance: float) -> tuple[list, np.ndarray, np.ndarray]:
    """Per-spec meshes of a slab and their concatenation (the specs' solids never overlap: pieces
    that do are one spec, :class:`.plan.FusedSpec`, meshed as their union)."""
    meshes = [spec_mesh(spec, tolerance) for spec in plan.specs]
    verts, tris, base = [], [], 0
    for v, f in meshes:
        verts.append(v)
        tris.append(f + base)
        base += len(v)
    return meshes, np.vstack(verts), np.vstack(tris)


def build_slabs(plans: list[SlabPlan], params: BuildParams, progress: ProgressFn = None) -> list[BuiltSlab]:
    """Kernel solids, meshes and checks for every planned slab (in order); empty slabs are left out."""
    from . import occ

    built = []
    plans = [p for p in plans if p.specs]
    with KernelProcess(params.kernel_timeout) as kp:
        if plans:
            kp.submit(kernel_job, plans[0], params)
        for n, plan in enumerate(plans):
            where = f"layer {plan.index} (z {plan.z0:g} to {plan.z1:g} mm)"
            if n + 1 < len(plans):  # the child builds the next slab while this one is meshed here
                kp.submit(kernel_job, plans[n + 1], params)
            meshes, verts, tris = slab_mesh(plan, params.mesh_tolerance)
            answers = kp.collect(where)
            if any(why is not None for _, why in answers):
                for k, (spec, (_, why)) in enumerate(zip(plan.specs, answers)):
                    if why is not None:  # the kernel built the solid without the contours inside
                        plan.specs[k] = spec.alone
                        plan.withdrawn.append(spec.note)
                        plan.notes.append(spec.note.split("; built from z ")[0]
                                          + f" and are not built (fusing them with the piece they cross failed: {why})")
                meshes, verts, tris = slab_mesh(plan, params.mesh_tolerance)
            answers = [solids for solids, _ in answers]
            shapes, vols = [], []
            for spec, solids, mesh in zip(plan.specs, answers, meshes):
                vs = [v for _, v in solids]
                _check_mesh_volume(mesh, sum(vs), spec.label, params)
                shapes += [occ.from_bytes(b) for b, _ in solids]
                vols += vs
            slab = BuiltSlab(plan, shapes, vols, verts, tris)
            note = check_slab_volume(slab, params, where)
            if note:
                plan.notes.append(note)
            built.append(slab)
            report(progress, "slabs", n + 1, len(plans))
    return built


def _check_mesh_volume(mesh, vol: float, where: str, params: BuildParams) -> None:
    mv = mesh_volume(*mesh)
    if abs(mv - vol) > 0.01 * abs(vol) + params.volume_abs_tol:
        raise LoftError(f"{where}: its tessellation encloses {mv:.6g} mm^3 but the solid {vol:.6g} mm^3",
                        hint="try another mesh tolerance")


def check_slab_volume(slab: BuiltSlab, params: BuildParams, where: str) -> str | None:
    """Slab volume against the prismatoid estimate of its sections.

    Raises LoftError on a slab of one-to-one lofts (where a twisted or
    wrongly matched loft shows). Where contours split, merge or vanish the
    sections do not bound the volume the same way (the estimate assumes an
    area varying smoothly through the slab), so a mismatch there is returned
    as a note; the pieces were each checked against their exact volume.
    """
    v, p = slab.volume, slab.plan.prismatoid
    rel = params.split_volume_rel_tol if slab.plan.topology else params.volume_rel_tol
    allow = rel * abs(p) + params.volume_abs_tol + 0.5 * (slab.plan.z1 - slab.plan.z0) * slab.plan.perimeter \
        * params.side_tolerance
    low = p - allow
    high = np.inf if slab.plan.encloses else p + allow
    if not (low <= v <= high) and slab.plan.alternative is not None:
        q, why = slab.plan.alternative
        allow_q = rel * abs(q) + params.volume_abs_tol + 0.5 * (slab.plan.z1 - slab.plan.z0) \
            * slab.plan.perimeter * params.side_tolerance
        if abs(v - q) <= allow_q:  # the sides agree with their planes' sections: the mid one is off
            return (f"{where}: {why}, so the prismatoid estimate {p:.6g} mm^3 does not apply (the slab holds "
                    f"{v:.6g} mm^3, {100 * (v / p - 1):+.1f} %); checked instead against the frustum of its "
                    f"planes' sections, {q:.6g} mm^3 ({100 * (v / q - 1):+.1f} %)")
    if not (low <= v <= high):
        ruled = all(piece.outer.v_degree == 1 and all(h.v_degree == 1 for h in piece.holes)
                    for spec in slab.plan.specs for piece in spec.adds)
        if ruled and abs(v / p - 1) <= params.ruled_volume_rel_tol:
            # a ruled side between contours far apart cuts inside (or outside)
            # the surface: that loss is geometry, not a twist. Twisted pairs
            # are refused before lofting and every piece was checked against
            # its exact specified volume; the mismatch is reported. (Pairing
            # the rulings for low twist does not close it: the bunny's 20 mm
            # slab 4 is -17 % paired, -14 % paired by arc length.)
            return (f"{where}: ruled sides {100 * (v / p - 1):+.1f} % in volume against the sliced "
                    "surface (h/6 (A0 + 4 Am + A1)); thinner slabs or curved sides follow it closer")
        if slab.plan.topology:
            return (f"{where}: slab volume {v:.6g} mm^3 differs from the prismatoid estimate {p:.6g} mm^3 "
                    f"by {100 * (v / p - 1):+.1f} % (contours split, merge or end in this slab)")
        raise LoftError(f"{where}: slab volume {v:.6g} mm^3 differs from the prismatoid estimate "
                        f"h/6 (A0 + 4 Am + A1) = {p:.6g} mm^3 of its sections by {100 * (v / p - 1):+.1f} % "
                        "(a twisted or wrongly matched loft)",
                        hint=retry_hint([piece for spec in slab.plan.specs for piece in spec.adds]))
