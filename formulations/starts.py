"""Seeded start layouts shared by the multi-start formulations, and their screening.

:func:`draw_starts` draws seeded uniform layouts and :func:`buildable_candidates`
uniform ones carried onto buildable angles; :func:`screened_starts`, the one start
screening of every multi-start formulation, keeps the buildable candidates with the best
margins (:func:`batch_margins`: one :meth:`.Problem.cost_batch` call, or an IPOPT
builder's own scores), distinct up to permutation (and symmetry).  :class:`PlanGeometry` computes module positions and the keep-out penalty of
many layouts at once in numpy (the same formulas as :meth:`.Problem.plan_view` and
:meth:`.Problem.keepout_penalty`, without a CasADi call per layout).
:class:`LayoutSymmetry` finds the rotations and reflections of the payload that leave
the cost unchanged, so that layouts equal up to symmetry and permutation are
recognised as one.
"""

from __future__ import annotations

import math

import numpy as np

from casadi_codesign.cost.problem import Problem, canonical_theta
from casadi_codesign.errors import CodesignError
from casadi_codesign.vehicle.keepout import BUILDABLE_TOL, disk_radii
from casadi_codesign.vehicle.mount import mount_pose_sx, mount_poses

__all__ = [
    "LayoutSymmetry",
    "PlanGeometry",
    "batch_margins",
    "buildable_candidates",
    "draw_starts",
    "screened_starts",
    "spread_layouts",
]


def draw_starts(n: int, starts: int, rng: np.random.Generator, first: np.ndarray) -> list[np.ndarray]:
    """``first`` (canonical) and up to ``starts - 1`` uniform random layouts of ``n`` angles in rad.

    Candidates closer than 1e-3 rad (every angle, wrapped) to a start already drawn are
    redrawn, at most ``100 * starts`` draws in all, so fewer starts may come back.
    """
    out = [canonical_theta(first)]
    tries = 0
    while len(out) < starts and tries < 100 * starts:
        tries += 1
        cand = canonical_theta(rng.uniform(0.0, 2 * np.pi, n))
        if all(np.max(np.abs(np.angle(np.exp(1j * (cand - o))))) > 1e-3 for o in out):
            out.append(cand)
    return out


def spread_layouts(problem, count: int, rng: np.random.Generator, attempts: int = 200) -> np.ndarray:
    """Up to ``count`` seeded random buildable layouts (rad), shape (k, N), k ≤ count.

    Uniform angles almost never give a buildable layout when N modules nearly fill the
    module-centre curve (64 on the platform), so the modules are spread along the curve
    by arc length: a uniform offset plus gaps of at least the clearance, the rest of the
    curve split by a flat Dirichlet draw (uniform over such spacings).  Where that
    rarely clears the payload (tight corners: 8 modules on the pallet), the rest are
    placed going round the curve like :meth:`.Problem.greedy_fit`: each at the first
    angle, a random extra arc beyond the previous module, where a single module clears
    the payload and whose centre is the clearance from the previous one, the extras
    splitting 90–100 % of the arc the tightest such placement leaves over.  Each draw is
    kept only if :meth:`.Problem.buildable` (exact payload keep-out and spacing of every
    pair) says so; at most ``attempts / 10 × count`` draws of the first kind and
    ``attempts × count`` of the second.
    """
    n = problem.n_modules
    out = []
    curve = problem.module_centre_curve(8192)
    seg_c = np.linalg.norm(np.diff(np.vstack([curve, curve[:1]]), axis=0), axis=1)
    s_curve = np.r_[0.0, np.cumsum(seg_c)]
    phi_curve = np.r_[np.linspace(0.0, 2 * np.pi, curve.shape[0], endpoint=False), 2 * np.pi]
    arc_gap = problem.clearance * 1.002  # arcs are a little longer than their chords
    arc_slack = float(s_curve[-1]) - n * arc_gap
    for _ in range(max(1, attempts // 10) * count if arc_slack >= 0 else 0):
        gaps = arc_gap + arc_slack * rng.dirichlet(np.ones(n))
        s_mod = np.mod(rng.uniform(0.0, s_curve[-1]) + np.cumsum(gaps), s_curve[-1])
        theta = np.interp(s_mod, s_curve, phi_curve)
        if problem.buildable(theta, wrap=True):
            out.append(theta)
            if len(out) == count:
                return np.array(out)
    samples = 8192
    phi = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    centres, clear = problem.single_module_clearance(phi)
    seg = np.linalg.norm(np.diff(np.vstack([centres, centres[:1]]), axis=0), axis=1)
    s_grid = np.r_[0.0, np.cumsum(seg)[:-1]]
    length = float(seg.sum())
    ok_idx = np.flatnonzero(clear >= 0)
    if ok_idx.size == 0:
        return np.zeros((0, n))
    m = ok_idx.size
    ok_s = np.r_[s_grid[ok_idx], s_grid[ok_idx] + length]
    ok_c = np.vstack([centres[ok_idx], centres[ok_idx]])
    ok_phi = np.r_[phi[ok_idx], phi[ok_idx]]
    clearance = problem.clearance

    def place(k0: int, extras: np.ndarray):
        ks = [k0]
        for e in extras[: n - 1]:
            k = ks[-1]
            lo = max(int(np.searchsorted(ok_s, ok_s[k] + e)), k + 1)
            cand = np.arange(lo, k0 + m)
            far = np.flatnonzero(np.linalg.norm(ok_c[cand] - ok_c[k], axis=1) >= clearance)
            if far.size == 0:
                return None
            ks.append(int(cand[far[0]]))
        if np.linalg.norm(ok_c[ks[-1]] - ok_c[k0]) < clearance:
            return None
        return ks

    for _ in range(attempts * count):
        k0 = int(rng.integers(m))
        tight = place(k0, np.zeros(n))
        if tight is None:
            continue
        slack = max(0.0, ok_s[k0] + length - ok_s[tight[-1]] - clearance)
        # Nearly all the slack, so the modules go all round (a bunched layout cannot hover).
        ks = place(k0, slack * rng.uniform(0.9, 1.0) * rng.dirichlet(np.ones(n)))
        if ks is None:
            continue
        theta = ok_phi[ks]
        if problem.buildable(theta, wrap=True):
            out.append(theta)
            if len(out) == count:
                break
    return np.array(out).reshape(-1, n)


class PlanGeometry:
    """Plan-view geometry and keep-out penalty of many layouts of ``problem`` (numpy, metres).

    Module ``i`` sits where its mount puts it (:mod:`casadi_codesign.vehicle.mount`:
    centre and rod direction ``ψ_i`` of ``theta_i``); its rotors at ``arm_length`` and
    ``yaw + rotor_angles`` (``yaw = ψ_i`` for radial modules, plus ``yaw_offset``):
    the formulas of the rigid-body model, vectorized over layouts.
    """

    def __init__(self, problem: Problem):
        mod = problem.module
        outline = np.asarray(problem.payload.outline, dtype=float)
        self.n = problem.n_modules
        self.a = outline
        self.e = np.roll(outline, -1, axis=0) - outline
        self.ee = (self.e * self.e).sum(-1)
        self.rod = float(mod.rod_length)
        self.mount = mod.mount
        self.arm = float(mod.arm_length)
        self.radial = mod.orientation == "radial"
        self.yaw_offset = float(mod.yaw_offset)
        self.rotor_angles = np.asarray(mod.rotor_angles, dtype=float)
        self.need = disk_radii(mod) + mod.rotor_gap  # (5,): rotors 1-4, hub
        self.need_flat = np.tile(self.need, self.n)
        self.inv_ee = 1.0 / self.ee
        self.rotor_angles5 = np.append(self.rotor_angles, 0.0)
        self.arm5 = np.array([self.arm] * 4 + [0.0])
        self.clearance = float(problem.clearance)
        self.pairs = np.triu_indices(self.n, 1)

    def _poses(self, th: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x and y of every module centre and its rod direction, each of th's shape."""
        th = np.asarray(th, dtype=float)
        poses = mount_poses(th.ravel(), self.a, self.rod, self.mount)
        shape = th.shape
        return poses.centres[:, 0].reshape(shape), poses.centres[:, 1].reshape(shape), poses.rod_yaw.reshape(shape)

    def _centres(self, th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x and y of every module centre, each of th's shape."""
        return self._poses(th)[:2]

    def _xy(self, th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x and y of every disk centre, each shape th.shape + (5,): rotors 1-4, then the module centre."""
        cx, cy, rod_yaw = self._poses(th)
        yaw = (rod_yaw if self.radial else 0.0 * rod_yaw) + self.yaw_offset
        ang = yaw[..., None] + self.rotor_angles5
        x = cx[..., None] + self.arm5 * np.cos(ang)
        y = cy[..., None] + self.arm5 * np.sin(ang)
        return x, y

    def disks(self, thetas: np.ndarray) -> np.ndarray:
        """Disk centres, shape (M, N, 5, 2): each module's four rotor axes, then its centre."""
        x, y = self._xy(np.asarray(thetas, dtype=float))
        return np.stack([x, y], axis=-1)

    def module_clearance(self, phi) -> np.ndarray:
        """Payload clearance (m) of one module at each angle ``phi`` (rad), from unsigned edge distances.

        The least of its five disks' ``dist - r_D - g``: the payload part of
        :meth:`penalty` is ``sum max(0, buffer - clearance)`` per disk, so this is zero
        exactly where that part starts to grow (equal to the exact signed clearance
        of :meth:`.Problem.single_module_clearance` while the disk centres lie outside
        the outline).
        """
        ph = np.atleast_1d(np.asarray(phi, dtype=float))
        x, y = self._xy(ph)  # (k, 5)
        rx = x[..., None] - self.a[:, 0]
        ry = y[..., None] - self.a[:, 1]
        u = np.minimum(np.maximum((rx * self.e[:, 0] + ry * self.e[:, 1]) * self.inv_ee, 0.0), 1.0)
        qx, qy = rx - u * self.e[:, 0], ry - u * self.e[:, 1]
        dist = np.sqrt((qx * qx + qy * qy).min(axis=-1))
        return (dist - self.need).min(axis=-1)

    def penalty_function(self, buffer: float = 0.0):
        """``f(theta) -> float``: :meth:`penalty` of one layout (N,), the same formulas as a CasADi SX function.

        Called through CasADi's buffer interface (``Function.buffer``: no argument
        conversion), which is several times faster than the numpy version for one
        layout; a search calls it once per objective evaluation.
        """
        import casadi as ca

        th = ca.SX.sym("theta", self.n)
        pen, cx, cy = 0, [], []
        for i in range(self.n):
            c, s = ca.cos(th[i]), ca.sin(th[i])
            reach, rod_yaw = mount_pose_sx(th[i], self.a, self.rod, self.mount)
            x0, y0 = reach * c, reach * s
            cx.append(x0)
            cy.append(y0)
            yaw = (rod_yaw if self.radial else 0.0) + self.yaw_offset
            for arm, alpha, need in zip(self.arm5, self.rotor_angles5, self.need):
                px, py = x0 + arm * ca.cos(yaw + alpha), y0 + arm * ca.sin(yaw + alpha)
                d2 = 1e300
                for (ax, ay), (ex, ey), inv in zip(self.a, self.e, self.inv_ee):
                    rx, ry = px - ax, py - ay
                    u = ca.fmin(ca.fmax((rx * ex + ry * ey) * inv, 0.0), 1.0)
                    qx, qy = rx - u * ex, ry - u * ey
                    d2 = ca.fmin(d2, qx * qx + qy * qy)
                pen = pen + ca.fmax(need + buffer - ca.sqrt(d2), 0.0)
        if self.n > 1 and self.clearance > 0:
            for i, j in zip(*self.pairs):
                gap = ca.sqrt((cx[i] - cx[j]) ** 2 + (cy[i] - cy[j]) ** 2)
                pen = pen + ca.fmax(self.clearance + buffer - gap, 0.0)
        fn = ca.Function("keepout_penalty", [th], [pen])
        buf, run = fn.buffer()
        arg, res = np.zeros(self.n), np.zeros(1)
        buf.set_arg(0, memoryview(arg))
        buf.set_res(0, memoryview(res))

        def penalty(theta) -> float:
            arg[:] = theta
            run()
            return float(res[0])

        penalty.function, penalty.buffer = fn, buf  # keep them alive with the closure
        return penalty

    def spacing_ok(self, thetas: np.ndarray, buffer: float = 0.0) -> np.ndarray:
        """Rows of ``thetas`` (M, N) whose module centres are all ``clearance + buffer`` apart, shape (M,)."""
        th = np.atleast_2d(np.asarray(thetas, dtype=float))
        if self.n < 2 or self.clearance <= 0:
            return np.ones(th.shape[0], dtype=bool)
        cx, cy = self._centres(th)
        i, j = self.pairs
        gap2 = (cx[:, i] - cx[:, j]) ** 2 + (cy[:, i] - cy[:, j]) ** 2
        return (gap2 >= (self.clearance + buffer) ** 2).all(axis=1)

    def penalty(self, thetas: np.ndarray, buffer: float = 0.0) -> np.ndarray:
        """:meth:`.Problem.keepout_penalty` of every row of ``thetas`` (M, N), shape (M,), metres."""
        th = np.atleast_2d(np.asarray(thetas, dtype=float))
        m = th.shape[0]
        if m == 0:
            return np.zeros(0)
        x, y = self._xy(th)
        rx = x.reshape(m, -1, 1) - self.a[:, 0]  # (M, 5N, E)
        ry = y.reshape(m, -1, 1) - self.a[:, 1]
        u = np.minimum(np.maximum((rx * self.e[:, 0] + ry * self.e[:, 1]) * self.inv_ee, 0.0), 1.0)
        qx, qy = rx - u * self.e[:, 0], ry - u * self.e[:, 1]
        dist = np.sqrt((qx * qx + qy * qy).min(axis=-1))  # (M, 5N)
        pen = np.maximum(self.need_flat + buffer - dist, 0.0).sum(axis=1)
        if self.n > 1 and self.clearance > 0:
            i, j = self.pairs
            cx, cy = x[..., 4], y[..., 4]
            gap = np.sqrt((cx[:, i] - cx[:, j]) ** 2 + (cy[:, i] - cy[:, j]) ** 2)
            pen = pen + np.maximum(self.clearance + buffer - gap, 0.0).sum(axis=1)
        return pen


class LayoutSymmetry:
    """Rotations and reflections of the payload that leave the cost of every layout unchanged.

    A candidate ``theta -> sign * theta + offset`` (rotation by ``offset``, or with
    ``sign = -1`` the reflection about the line at ``offset / 2``) is kept when it maps
    the outline's vertex set onto itself (1e-9 m) and the margin, J* and keep-out
    penalty of three seeded random layouts agree with their images' to 1e-9 relative
    (so the payload's mass properties, the module and the disturbance model are
    symmetric too).  :attr:`transforms` always holds the identity first.  The cost of a
    layout is also invariant under permutations of its angles (identical modules).
    """

    def __init__(self, transforms=((1, 0.0),)):
        self.transforms: list[tuple[int, float]] = [(int(s), float(o)) for s, o in transforms]

    @classmethod
    def detect(cls, problem: Problem, backend: str, geometry: PlanGeometry | None = None) -> LayoutSymmetry:
        """The symmetries of ``problem`` (class docstring), checked on ``backend``'s cost."""
        geometry = geometry or PlanGeometry(problem)
        v = np.asarray(problem.payload.outline, dtype=float)
        ang = np.arctan2(v[:, 1], v[:, 0])
        cands: list[tuple[int, float]] = []
        for sign in (1, -1):
            for k in range(len(v)):
                off = float(np.mod(ang[k] - sign * ang[0], 2 * np.pi))
                if sign == 1 and min(off, 2 * np.pi - off) < 1e-12:
                    continue  # the identity
                if all(s != sign or abs(np.angle(np.exp(1j * (o - off)))) > 1e-12 for s, o in cands):
                    cands.append((sign, off))
        tests = np.random.default_rng(12345).uniform(0.0, 2 * np.pi, (3, problem.n_modules))

        def values(th):
            try:
                m, j = problem.cost(th, backend, wrap=True)
            except CodesignError:
                return None
            return np.array([m, j, float(geometry.penalty(th)[0])])

        ref = [values(th) for th in tests]
        out = cls()
        if any(r is None for r in ref):
            return out
        for sign, off in cands:
            c, s = math.cos(off), math.sin(off)
            img = v @ (np.array([[c, s], [-s, c]]) if sign == 1 else np.array([[c, s], [s, -c]]))
            if np.linalg.norm(img[:, None] - v[None], axis=-1).min(axis=1).max() > 1e-9:
                continue
            for th, r in zip(tests, ref):
                w = values(sign * th + off)
                if w is None or np.any(np.abs(w - r) > 1e-9 * np.maximum(np.abs(r), 1e-12) + 1e-15):
                    break
            else:
                out.transforms.append((sign, off))
        return out

    def orbit(self, theta: np.ndarray) -> np.ndarray:
        """Every image of ``theta`` to compare against, shape (G N, N).

        The canonical (sorted) image under each transform, in each of its N cyclic
        shifts: comparing a canonical layout with these rows covers the reorderings
        that wrapping at 2π produces (see :meth:`distance`).
        """
        th = np.asarray(theta, dtype=float)
        imgs = [canonical_theta(s * th + o) for s, o in self.transforms]
        return np.array([np.roll(im, k) for im in imgs for k in range(th.size)])

    @staticmethod
    def distance(theta: np.ndarray, images: np.ndarray) -> np.ndarray:
        """Largest wrapped angle difference (rad) between canonical ``theta`` and each row of ``images``.

        With ``images`` from :meth:`orbit`, the least of these is the distance of the
        two layouts up to the symmetries and permutations.
        """
        d = np.mod(canonical_theta(theta) - images + np.pi, 2 * np.pi) - np.pi
        return np.abs(d).max(axis=-1)


def buildable_candidates(problem: Problem, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` seeded uniform draws carried onto buildable angles (:func:`.smooth_cells.buildable_draws`), canonical.

    Rows where some module had nowhere to go are dropped, so fewer may come back.
    """
    from .smooth_cells import buildable_draws

    placed = buildable_draws(problem, rng.uniform(0.0, 2 * np.pi, (count, problem.n_modules)))
    return np.array([canonical_theta(th) for th in placed if np.all(np.isfinite(th))]).reshape(-1, problem.n_modules)


def batch_margins(problem: Problem, backend: str = "python", threads: int = 1):
    """``scores(thetas)`` for :func:`screened_starts`: margins in one :meth:`.Problem.cost_batch` call.

    Layouts whose keep-out penalty (:class:`PlanGeometry`, 10 nm tolerance) does not vanish
    score NaN without being evaluated.  On ``"c"`` (the mapped generated cost) margins that
    tie to rounding, such as mirror images, may sort in another order than on the scipy path.
    """
    geometry = PlanGeometry(problem)

    def scores(thetas: np.ndarray) -> np.ndarray:
        out = np.full(len(thetas), np.nan)
        ok = geometry.penalty(thetas, -BUILDABLE_TOL) <= 0.0 if len(thetas) else np.zeros(0, dtype=bool)
        if ok.any():
            out[ok] = problem.cost_batch(thetas[ok], backend=backend, threads=threads, wrap=True).margins
        return out

    return scores


def screened_starts(
    problem: Problem,
    starts: int,
    first: np.ndarray,
    candidates: np.ndarray,
    scores,
    fill,
    symmetry: LayoutSymmetry | None = None,
    distinct: float = 1e-2,
    spread=None,
) -> list[np.ndarray]:
    """Start 0 is ``first``; each further start the best-scored buildable candidate not taken yet.

    ``candidates`` (rows, rad; e.g. :func:`buildable_candidates`) are scored by
    ``scores(thetas)`` (margins, NaN where none: e.g. :func:`batch_margins` or a
    builder's :meth:`~.nlp_builder.NlpBuilder.screen_scores`); best first (ties in
    candidate order), those that are buildable (exact check) and more than ``distinct``
    rad from every start taken (angle by angle; with ``symmetry``, up to its transforms
    and the cyclic shifts of the sorted angles) become the starts.  Too few:
    ``spread(missing)``, when given, proposes more layouts (e.g. :func:`spread_layouts`),
    screened the same way; then ``fill()`` (plain draws) fills the list.  Layouts that
    cannot hover or whose margin is not finite are never picked by score.
    """
    out = [canonical_theta(first)]
    if starts == 1:
        return out

    def orbit(th):
        return th[None, :] if symmetry is None else symmetry.orbit(th)

    taken = [orbit(out[0])]

    def take(pool: np.ndarray) -> None:
        if not len(pool):
            return
        score = np.asarray(scores(pool), dtype=float)
        score = np.where(np.isfinite(score), score, -np.inf)
        for k in np.argsort(-score, kind="stable"):
            if len(out) == starts or not np.isfinite(score[k]):
                break
            th = pool[k]
            if LayoutSymmetry.distance(th, np.vstack(taken)).min() <= distinct or not problem.buildable(th, wrap=True):
                continue
            out.append(th)
            taken.append(orbit(th))

    take(np.sort(np.mod(np.asarray(candidates, dtype=float), 2 * np.pi), axis=1))
    if len(out) < starts and spread is not None:
        # Too few buildable candidates (modules nearly filling the module-centre curve, where
        # module-by-module draws run out of room): layouts spread by arc length along the curve.
        take(np.array([canonical_theta(th) for th in spread(starts - len(out))]).reshape(-1, problem.n_modules))
    if len(out) < starts:  # too few buildable candidates: fill with plain draws
        out.extend(list(fill())[: starts - len(out)])
    return out
