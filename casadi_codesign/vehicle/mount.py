r"""Where a module sits for an attachment angle: the mount (plan view, payload frame).

A mount maps the attachment angle :math:`\theta` of one module to its **pose**: the
distance :math:`\rho(\theta)` of the module centre from ``O`` along the ray at
:math:`\theta` (the centre is :math:`\rho\,(\cos\theta, \sin\theta)`), the direction
:math:`\psi(\theta)` of its rod (the angle of the rod's direction, from its foot on the
payload to the module centre) and the rod's foot, the **attachment point** on the
outline :math:`\Gamma`.  A radially oriented module (``ThrustModule.orientation``) has its
frame's ``x`` axis along the rod.

``"normal"`` (default): the rod is square to the payload
    The module centre lies on the outer **parallel curve** of the outline at the rod
    length :math:`L`: the boundary of :math:`P \oplus D_L` (the payload region grown by
    a disk of radius :math:`L`), made of every edge shifted out by :math:`L` along its
    outward normal, joined by circular arcs of radius :math:`L` about the convex
    vertices.  The ray meets that curve once when :math:`P` is convex; otherwise its
    outermost crossing is used (the outer boundary, which bridges notches narrower than
    :math:`2L`).  The rod runs from the nearest point of :math:`\Gamma` to the centre:
    along the edge's outward normal on a shifted edge, from the vertex on an arc.

    *Buildable by construction on a convex outline.*  Let :math:`c` be the centre,
    :math:`f` the foot and :math:`n = (c - f)/L` the rod direction.  On a shifted edge
    :math:`P` lies in the half-plane :math:`\{x : (x - f)\cdot n \le 0\}` behind the
    edge; on an arc :math:`n` lies in the vertex's normal cone, so :math:`P` lies in the
    same half-plane (a convex set lies behind every supporting line).  A point
    :math:`r` of the module is therefore at least :math:`L + (r - c)\cdot n` from
    :math:`P`.  A radially oriented X module (rod along its ``x`` axis, rotors at
    :math:`\pm 45°, \pm 135°` and ``arm_length`` :math:`a`) has :math:`(r - c)\cdot n
    \ge -a\cos 45°` at every rotor axis and :math:`\ge -r_h` on its hub, so every rotor
    disk clears :math:`P` by ``rotor_gap`` :math:`g` whenever
    :math:`L \ge a\cos 45° + r_p + g` (:meth:`.ThrustModule.straight_edge_rod`), at every
    angle.  Where the outline is concave, near a notch the rotors can still reach the
    payload, and the keep-out constraints (:mod:`.keepout`) decide, as strictly as
    anywhere.

    *Smoothness.*  The parallel curve of a convex set is :math:`C^1`, so
    :math:`\theta \mapsto` centre is :math:`C^1`; the rod direction is continuous but
    turns only on the arcs, so its derivative (and the rotor positions') jumps where an
    arc meets a shifted edge (:func:`mount_breakpoints`).

``"ray"``: the rod along the ray
    The centre sits :math:`L` beyond the outermost crossing of the ray with
    :math:`\Gamma` (:func:`~casadi_codesign.payload.geometry.ray_exit_distance`), the rod
    along the ray (:math:`\psi = \theta`), the foot at that crossing.  On a straight edge
    the rod is then tilted from the edge normal by the angle between ray and normal, and
    the rotors swing into the payload a few degrees away from the normal.  Kept for
    comparison with results obtained with it.

The same formulas are written twice: in numpy (:func:`mount_poses`, many angles at once)
and as CasADi ``SX`` (:func:`mount_pose_sx`, for the model and its derivatives by
automatic differentiation); tests hold them equal and check the normal mount against
shapely's distances and buffers.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import GeometryError, ParameterError

__all__ = [
    "MOUNTS",
    "MountPoses",
    "mount_breakpoints",
    "mount_function",
    "mount_pose_sx",
    "mount_poses",
    "parallel_curve",
]

#: Mount models (module docstring).
MOUNTS = ("normal", "ray")

#: Relative tolerance of the piece tests (parameter on a shifted edge, side of an arc's cone).
_PIECE_TOL = 1e-12


def check_mount(mount: str) -> str:
    """``mount`` if it names a mount model, else :class:`ParameterError` naming the valid ones."""
    if mount not in MOUNTS:
        raise ParameterError(f"mount must be one of {', '.join(MOUNTS)}, got {mount!r}")
    return mount


class _Pieces:
    """The shifted edges and vertex arcs of the parallel curve of ``outline`` (CCW) at distance ``rod``."""

    def __init__(self, outline: np.ndarray, rod: float):
        a = np.asarray(outline, dtype=float)
        e = np.roll(a, -1, axis=0) - a
        length = np.linalg.norm(e, axis=1)
        normal = np.column_stack([e[:, 1], -e[:, 0]]) / length[:, None]  # outward for a CCW outline
        self.rod = float(rod)
        self.a, self.e, self.normal = a + self.rod * normal, e, normal
        e_prev = np.roll(e, 1, axis=0)
        convex = e_prev[:, 0] * e[:, 1] - e_prev[:, 1] * e[:, 0] > 0
        self.vertex = a[convex]
        self.n_prev = np.roll(normal, 1, axis=0)[convex]
        self.n_next = normal[convex]
        self.n_edges = len(a)


def parallel_curve(outline: np.ndarray, rod: float) -> _Pieces:
    """The pieces of the outer parallel curve of ``outline`` at distance ``rod`` (m)."""
    return _Pieces(outline, rod)


class MountPoses:
    """Poses of modules at many angles (numpy): see :func:`mount_poses`.

    Attributes
    ----------
    reach : ndarray, shape (k,)
        Distance of the module centre from ``O`` along its ray, m.
    rod_yaw : ndarray, shape (k,)
        Direction of the rod (foot to centre), rad.
    centres : ndarray, shape (k, 2)
        Module centres, m.
    feet : ndarray, shape (k, 2)
        Attachment points (the rods' feet on the outline), m.
    piece : ndarray of int, shape (k,)
        Which piece holds the centre: edge ``j`` shifted out (``j``), or the arc of the
        ``j``-th convex vertex (``n_edges + j``); for the ray mount the edge crossed.
    """

    __slots__ = ("reach", "rod_yaw", "centres", "feet", "piece")

    def __init__(self, reach, rod_yaw, centres, feet, piece):
        self.reach, self.rod_yaw, self.centres, self.feet, self.piece = reach, rod_yaw, centres, feet, piece


def _ray_segments(dx, dy, a, e):
    """Ray parameter ``t`` of the crossing with each segment ``a → a + e`` and whether it counts, (k, m) each."""
    denom = dx * e[None, :, 1] - dy * e[None, :, 0]
    ok = np.abs(denom) > 1e-12
    safe = np.where(ok, denom, 1.0)
    t = (a[None, :, 0] * e[None, :, 1] - a[None, :, 1] * e[None, :, 0]) / safe
    s = (a[None, :, 0] * dy - a[None, :, 1] * dx) / safe
    return t, ok & (s >= -_PIECE_TOL) & (s <= 1 + _PIECE_TOL) & (t > 0)


def mount_poses(theta, outline: np.ndarray, rod: float, mount: str = "normal") -> MountPoses:
    """Poses of one module at each angle ``theta`` (rad, scalar or shape (k,)) for ``mount``.

    ``outline`` is the payload outline (n × 2, CCW, metres, containing ``O``) and
    ``rod`` the rod length ``L`` (m).  See the module docstring for both mounts.
    """
    check_mount(mount)
    theta = np.atleast_1d(np.asarray(theta, dtype=float))
    outline = np.asarray(outline, dtype=float)
    dx, dy = np.cos(theta)[:, None], np.sin(theta)[:, None]
    if mount == "ray":
        e = np.roll(outline, -1, axis=0) - outline
        t, valid = _ray_segments(dx, dy, outline, e)
        t = np.where(valid, t, -np.inf)
        piece = np.argmax(t, axis=1)
        exit_ = t[np.arange(len(theta)), piece]
        _check_found(exit_, theta)
        reach = exit_ + rod
        feet = np.column_stack([exit_ * dx[:, 0], exit_ * dy[:, 0]])
        centres = np.column_stack([reach * dx[:, 0], reach * dy[:, 0]])
        return MountPoses(reach, theta.copy(), centres, feet, piece)
    pc = parallel_curve(outline, rod)
    t_seg, valid_seg = _ray_segments(dx, dy, pc.a, pc.e)
    v = pc.vertex
    q = dx * v[None, :, 0] + dy * v[None, :, 1]
    disc = q * q - (v * v).sum(axis=1)[None, :] + pc.rod**2
    t_arc = q + np.sqrt(np.maximum(disc, 0.0))
    wx, wy = t_arc * dx - v[None, :, 0], t_arc * dy - v[None, :, 1]
    tol = _PIECE_TOL * max(pc.rod, 1.0)
    in_cone = (pc.n_prev[None, :, 0] * wy - pc.n_prev[None, :, 1] * wx >= -tol) & (
        wx * pc.n_next[None, :, 1] - wy * pc.n_next[None, :, 0] >= -tol
    )
    valid_arc = (disc >= 0) & (t_arc > 0) & in_cone
    t = np.concatenate([np.where(valid_seg, t_seg, -np.inf), np.where(valid_arc, t_arc, -np.inf)], axis=1)
    piece = np.argmax(t, axis=1)
    reach = t[np.arange(len(theta)), piece]
    _check_found(reach, theta)
    centres = np.column_stack([reach * dx[:, 0], reach * dy[:, 0]])
    on_edge = piece < pc.n_edges
    j_edge = np.where(on_edge, piece, 0)
    j_arc = np.where(on_edge, 0, piece - pc.n_edges)
    if pc.rod > 0:
        rod_dir = np.where(on_edge[:, None], pc.normal[j_edge], (centres - v[j_arc]) / pc.rod)
    else:  # no rod: the module centre on the outline, oriented along the outward normal
        rod_dir = np.where(on_edge[:, None], pc.normal[j_edge], 0.5 * (pc.n_prev[j_arc] + pc.n_next[j_arc]))
    feet = np.where(on_edge[:, None], centres - pc.rod * pc.normal[j_edge], v[j_arc])
    rod_yaw = np.arctan2(rod_dir[:, 1], rod_dir[:, 0])
    return MountPoses(reach, rod_yaw, centres, feet, piece)


def _check_found(reach: np.ndarray, theta: np.ndarray) -> None:
    if not np.all(np.isfinite(reach)):
        bad = theta[~np.isfinite(reach)]
        raise GeometryError(
            f"the attachment ray at theta={bad[0]:.6g} rad meets no edge of the outline; "
            "the payload-frame origin must lie inside the outline"
        )


def _ray_exit_sx(dx, dy, a: np.ndarray, e: np.ndarray, best, best_yaw=None, yaws=None):
    """Outermost crossing of the ray ``(dx, dy)`` with segments ``a → a + e`` (SX), updating ``best``."""
    for k, ((ax, ay), (ex, ey)) in enumerate(zip(a, e)):
        denom = dx * ey - dy * ex
        ok = ca.fabs(denom) > 1e-12
        safe = ca.if_else(ok, denom, 1.0)
        t = (ax * ey - ay * ex) / safe
        s = (ax * dy - ay * dx) / safe
        valid = ca.logic_and(ok, ca.logic_and(ca.logic_and(s >= -_PIECE_TOL, s <= 1 + _PIECE_TOL), t > 0))
        if best_yaw is None:
            best = ca.if_else(valid, ca.fmax(best, t), best)
        else:
            take = ca.logic_and(valid, t > best)
            best = ca.if_else(take, t, best)
            best_yaw = ca.if_else(take, yaws[k], best_yaw)
    return best, best_yaw


def mount_pose_sx(angle, outline: np.ndarray, rod: float, mount: str = "normal"):
    """``(ρ, ψ)`` of one module at ``angle`` as CasADi ``SX`` (the formulas of :func:`mount_poses`).

    ``ρ`` (m) is the centre's distance from ``O`` along the ray, ``ψ`` (rad) the rod's
    direction.  Piecewise: each piece's expression with ``if_else`` selecting the
    outermost crossing, so CasADi's AD differentiates the piece that holds the centre.
    The expressions are written once per outline, rod and mount (:func:`mount_function`,
    cached) and replayed on an ``SX`` ``angle``: the same operations, without writing them out again
    for every module of every model (a sizing bisection builds one model per mass).
    """
    check_mount(mount)
    outline = np.asarray(outline, dtype=float)
    if not isinstance(angle, ca.SX):
        return _pose_expressions(angle, outline, rod, mount)
    key = (outline.tobytes(), outline.shape, float(rod), mount)
    fn = _POSE_FUNCTIONS.get(key)
    if fn is None:
        if len(_POSE_FUNCTIONS) >= 64:
            _POSE_FUNCTIONS.clear()
        fn = _POSE_FUNCTIONS[key] = mount_function(outline, rod, mount)
    reach, yaw = fn(angle)
    return reach, yaw


#: :func:`mount_function` by outline (bytes and shape), rod length and mount.
_POSE_FUNCTIONS: dict = {}


def _pose_expressions(angle, outline: np.ndarray, rod: float, mount: str):
    """The expressions of :func:`mount_pose_sx`, written out on ``angle``."""
    dx, dy = ca.cos(angle), ca.sin(angle)
    if mount == "ray":
        e = np.roll(outline, -1, axis=0) - outline
        best, _ = _ray_exit_sx(dx, dy, outline, e, ca.SX(-1.0))
        return best + rod, angle
    pc = parallel_curve(outline, rod)
    edge_yaw = np.arctan2(pc.normal[:, 1], pc.normal[:, 0])
    best, yaw = _ray_exit_sx(dx, dy, pc.a, pc.e, ca.SX(-1.0), ca.SX(0.0), [float(y) for y in edge_yaw])
    tol = _PIECE_TOL * max(pc.rod, 1.0)
    for (vx, vy), (px, py), (nx, ny) in zip(pc.vertex, pc.n_prev, pc.n_next):
        q = dx * vx + dy * vy
        disc = q * q - (vx * vx + vy * vy) + pc.rod**2
        t = q + ca.sqrt(ca.fmax(disc, 1e-300))
        wx, wy = t * dx - vx, t * dy - vy
        in_cone = ca.logic_and(px * wy - py * wx >= -tol, wx * ny - wy * nx >= -tol)
        take = ca.logic_and(ca.logic_and(disc >= 0, in_cone), t > best)
        best = ca.if_else(take, t, best)
        arc_yaw = ca.atan2(wy, wx) if pc.rod > 0 else float(np.arctan2(py + ny, px + nx))
        yaw = ca.if_else(take, arc_yaw, yaw)
    return best, yaw


def mount_function(outline: np.ndarray, rod: float, mount: str = "normal") -> ca.Function:
    """``angle (rad) → (reach (m), rod_yaw (rad))`` of one module, one SX function (``k_mount``).

    The model's own expression (written once; generated code maps it over the modules).
    """
    check_mount(mount)
    angle = ca.SX.sym("angle")
    reach, yaw = _pose_expressions(angle, np.asarray(outline, dtype=float), rod, mount)
    return ca.Function("k_mount", [angle], [reach, yaw], ["angle"], ["reach", "rod_yaw"])


def mount_breakpoints(outline: np.ndarray, rod: float, mount: str = "normal", samples: int = 7200) -> np.ndarray:
    """Angles (rad, sorted in [0, 2π)) where a module's pose is not smooth in its angle.

    Between two consecutive breakpoints the centre stays on one piece, so the pose, and
    the whole pipeline, is smooth in that module's angle.  ``"ray"``: the outline's
    vertices seen from ``O`` (a kink at a convex corner, a jump at a ray grazing a
    concave vertex).  ``"normal"``: the ends of the shifted edges on the outer curve
    (the rod direction starts or stops turning) and, on concave outlines, the angles
    where the outermost crossing jumps from one piece to another (where the curve
    bridges a notch); found on a grid of ``samples`` angles and refined by bisection
    to 1e-13 rad, together with every piece end that lies on the outer curve.
    """
    check_mount(mount)
    outline = np.asarray(outline, dtype=float)
    if mount == "ray":
        return np.unique(np.mod(np.arctan2(outline[:, 1], outline[:, 0]), 2 * np.pi))
    pc = parallel_curve(outline, rod)
    ends = np.vstack([pc.a, pc.a + pc.e])
    cand = np.mod(np.arctan2(ends[:, 1], ends[:, 0]), 2 * np.pi)
    # A piece end is a breakpoint when the outer curve passes through it.
    on_curve = np.abs(mount_poses(cand, outline, rod).reach - np.linalg.norm(ends, axis=1)) <= 1e-9 * max(rod, 1.0)
    found = list(cand[on_curve])
    grid = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    piece = mount_poses(grid, outline, rod).piece
    for k in np.flatnonzero(piece != np.roll(piece, -1)):
        lo, hi = grid[k], grid[k] + 2 * np.pi / samples
        p_lo = piece[k]
        while hi - lo > 1e-13:
            mid = 0.5 * (lo + hi)
            if mount_poses(mid, outline, rod).piece[0] == p_lo:
                lo = mid
            else:
                hi = mid
        found.append(np.mod(0.5 * (lo + hi), 2 * np.pi))
    found = np.sort(np.mod(np.asarray(found, dtype=float), 2 * np.pi))
    if found.size == 0:
        return found
    keep = np.r_[True, np.diff(found) > 1e-9]
    found = found[keep]
    if found.size > 1 and found[-1] - found[0] > 2 * np.pi - 1e-9:
        found = found[:-1]
    return found
