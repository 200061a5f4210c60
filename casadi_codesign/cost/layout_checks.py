"""Layout checks of a :class:`~casadi_codesign.cost.problem.Problem`: room, keep-out, spacing.

:class:`LayoutChecks` is mixed into ``Problem``; it holds the geometry questions of a
layout that need the problem's model and module but none of its control pipeline:
where module centres can go, whether N modules can fit at all (the up-front room
check), the exact keep-out report (:mod:`casadi_codesign.vehicle.keepout`), the
keep-out penalty of Nelder–Mead, where one module clears the payload, and a greedy
placement that shows how many modules do fit.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..angles import check_radians
from ..errors import ParameterError
from ..vehicle.keepout import ClearanceReport, clearance_report, keepout_penalty, part_clearances
from ..vehicle.mount import MountPoses, mount_poses

__all__ = ["LayoutChecks"]


class LayoutChecks:
    """Layout geometry methods of ``Problem`` (needs ``payload``, ``module``, ``model``, ``n_modules``, ``clearance``)."""

    def check_theta(self, theta: ArrayLike, wrap: bool = False) -> np.ndarray:
        """``theta`` as N float radians, refusing angles beyond one turn unless ``wrap``.

        Like ``--theta`` on the command line, any ``|θ| > 2π`` (plus 1 mrad) raises
        :class:`ParameterError`: such values are almost always degrees given as radians
        (``np.radians`` converts them).  ``wrap=True`` accepts angles of any number of
        turns on purpose (up to the model's ±16-turn sanity limit); they are read modulo
        2π, since the layout is periodic in each angle.  The returned array holds the
        values as given.
        """
        if not wrap and np.asarray(theta).dtype.kind in "iuf":
            values = np.asarray(theta, dtype=float).reshape(-1)
            if values.size and np.all(np.isfinite(values)):
                check_radians(
                    values,
                    "theta",
                    hint="convert degrees with numpy.radians, or pass wrap=True to give angles beyond one turn on "
                    "purpose",
                )
        return self.model.check_theta(theta)

    def mount_poses(self, phi) -> MountPoses:
        """Poses of one module at each angle ``phi`` (rad): centres, rod directions, attachment points (:mod:`.mount`)."""
        mod = self.module
        return mount_poses(phi, self.payload.outline, mod.rod_length, mod.mount)

    def attachment_points(self, theta) -> np.ndarray:
        """Attachment points (the rods' feet on the outline) of a layout, shape (N, 2), metres."""
        return self.mount_poses(self.model.check_theta(theta)).feet

    def module_centre_curve(self, samples: int = 2048) -> np.ndarray:
        """Points the module centres can occupy (the mount's curve, :mod:`.mount`), shape (samples, 2)."""
        return self.mount_poses(np.linspace(0.0, 2 * np.pi, samples, endpoint=False)).centres

    def _check_room(self) -> None:
        """Refuse N modules that certainly cannot all be ``clearance`` apart on the module-centre curve.

        Consecutive modules along the closed curve are joined by arcs at least as long
        as their chords, so ``N * clearance <= perimeter`` is necessary (not
        sufficient: the search reports when no buildable layout is found).  The message
        names the most modules a greedy placement fits (:meth:`greedy_fit`), which do fit.
        """
        if self.n_modules < 2 or self.clearance == 0:
            return
        pts = self.module_centre_curve()
        perimeter = float(np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1).sum())
        if self.n_modules * self.clearance > perimeter:
            fits, _ = self.greedy_fit()
            raise ParameterError(
                f"payload {self.payload.name!r} is too small for {self.n_modules} modules: the module "
                f"centres' curve is {perimeter:.3f} m long but {self.n_modules} modules need at least "
                f"{self.n_modules * self.clearance:.3f} m at clearance {self.clearance:.3f} m; "
                f"{self.fit_hint(fits)}"
            )

    def fit_hint(self, fits: int) -> str:
        """One sentence on how many modules are known to fit (from :meth:`greedy_fit`)."""
        if fits == 0:
            return (
                "no single module clears the payload at any angle: lengthen the rod (--rod-length) "
                "or shrink the rotor gap"
            )
        return (
            f"a greedy placement along the outline fits {fits} buildable module(s) (a lower bound on "
            f"the most that fit); use at most that many, a longer rod, or a smaller clearance"
        )

    def plan_view(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """Module centres (N, 2) and rotor axes (4N, 2) in the payload frame, metres."""
        th = self.model.check_theta(theta)
        centres, rotors = self.model.geometry(th)[:2]
        return centres.full()[:2].T, rotors.full()[:2].T

    def keepout_penalty(self, theta, buffer: float = 0.0) -> float:
        """Exact L1 penalty (m) of the payload keep-out and the spacing.

        ``sum max(0, r_D + g + buffer - dist)`` over module disks (:mod:`.keepout`) plus
        ``sum max(0, clearance + buffer - |c_i - c_j|)`` over module pairs: zero iff the
        payload clearance and the spacing both hold with ``buffer`` (m) to spare.
        """
        centres, rotors = self.plan_view(theta)
        pen = keepout_penalty(self.payload.outline, centres, rotors, self.module, buffer)
        if self.n_modules > 1 and self.clearance > 0:
            i, j = np.triu_indices(self.n_modules, 1)
            dist = np.linalg.norm(centres[i] - centres[j], axis=1)
            pen += float(np.clip(self.clearance + buffer - dist, 0.0, None).sum())
        return pen

    def clearance_report(self, theta: ArrayLike, wrap: bool = False) -> ClearanceReport:
        """Exact keep-out check of a layout (payload clearance, spacing, violations; :mod:`.keepout`).

        ``theta`` in radians within one turn unless ``wrap`` (:meth:`check_theta`).
        """
        centres, rotors = self.plan_view(self.check_theta(theta, wrap))
        return clearance_report(self.payload.outline, centres, rotors, self.module, self.clearance)

    def payload_clearance(self, theta: ArrayLike, wrap: bool = False) -> float:
        """Least module-disk-to-outline distance minus the rotor gap, m (negative: overlap)."""
        return self.clearance_report(theta, wrap).payload_clearance

    def buildable(self, theta: ArrayLike, wrap: bool = False) -> bool:
        """Payload clearance and spacing both hold for ``theta`` (radians; see :meth:`check_theta`)."""
        return self.clearance_report(theta, wrap).buildable

    def single_module_clearance(self, phi) -> tuple[np.ndarray, np.ndarray]:
        """Module centres (k, 2) and payload clearances (k,) of one module at each angle ``phi`` (rad).

        The payload clearance of a layout is the least of its modules' (each module's
        depends on its own angle only), so this maps where a module may go.
        """
        phi = np.atleast_1d(np.asarray(phi, dtype=float))
        mod = self.module
        poses = self.mount_poses(phi)
        centres = poses.centres
        yaw = (poses.rod_yaw if mod.orientation == "radial" else np.zeros_like(phi)) + mod.yaw_offset
        rotors = np.stack(
            [centres + mod.arm_length * np.column_stack([np.cos(yaw + a), np.sin(yaw + a)]) for a in mod.rotor_angles],
            axis=1,
        )
        part = part_clearances(self.payload.outline, centres, rotors.reshape(-1, 2), mod)
        return centres, part.min(axis=1)

    def greedy_fit(self, samples: int = 720, max_starts: int = 120) -> tuple[int, np.ndarray]:
        """Most modules a greedy placement fits, and that layout (rad).

        Angles where a single module clears the payload are sampled (``samples`` over
        the circle); from each of up to ``max_starts`` of them, modules are placed
        going round at every sampled angle whose centre is ``clearance`` from all
        placed ones.  The layout found is buildable (re-checked exactly), so the count
        is a lower bound on the most modules that fit.
        """
        phi = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
        centres, clear = self.single_module_clearance(phi)
        idx = np.flatnonzero(clear >= 0)
        if idx.size == 0:
            return 0, np.zeros(0)
        pts = centres[idx]
        apart = np.linalg.norm(pts[:, None] - pts[None], axis=-1) >= self.clearance
        best: list[int] = []
        for s in range(0, idx.size, max(1, idx.size // max_starts)):
            order = np.roll(np.arange(idx.size), -s)
            allowed = apart[order[0], order].copy()
            placed = [int(order[0])]
            while True:
                nxt = np.flatnonzero(allowed)
                if nxt.size == 0:
                    break
                k = int(order[nxt[0]])
                placed.append(k)
                allowed &= apart[k, order]
            if len(placed) > len(best):
                best = placed
        return len(best), phi[idx[best]]

    def module_distances(self, theta) -> np.ndarray:
        """Distances between module centres (m) for every pair ``i < j``, shape (N(N-1)/2,)."""
        th = self.model.check_theta(theta)
        centres = self.model.geometry(th)[0].full()[:2].T
        i, j = np.triu_indices(self.n_modules, 1)
        return np.linalg.norm(centres[i] - centres[j], axis=1)

    def spacing_violation(self, theta) -> float:
        """``sum_ij max(0, clearance - |c_i - c_j|)`` in metres: zero when no modules overlap."""
        if self.n_modules < 2:
            return 0.0
        return float(np.clip(self.clearance - self.module_distances(theta), 0.0, None).sum())
