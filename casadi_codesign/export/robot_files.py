"""The assembly as robot description files: ``assembly.urdf`` (URDF) and ``assembly.xml`` (MuJoCo MJCF).

Both are written from an :class:`~.assembly.Assembly` (body frame: origin ``O`` at the payload
outline's centroid, ``z`` up), numbers as Python's shortest round-trip decimal, so a reader gets
the package's values to the last bit.

URDF (:func:`urdf_text`)
    Link ``body`` is the frame ``O`` (massless); ``payload`` and ``module_i`` are links fixed to
    it with their own masses and inertias (payload: at its centre of mass, payload axes; module
    ``i``: at its centre, frame turned by its yaw, principal inertia), ``rotor_k`` massless
    links fixed to their module at the rotor hubs (z along the thrust).  A URDF library that
    sums the links gets the package's total mass, centre of mass and inertia.  Spin signs,
    yaw drag and thrust limits are not URDF notions: they are in a comment on each rotor link
    and in ``design.yaml``.

MJCF (:func:`mjcf_text`)
    One free body ``assembly`` whose frame is ``O``, with the package's total mass, centre of
    mass and full inertia (``<inertial>``; geometry is visual only, no contacts), one site per
    rotor, and one ``<motor>`` per rotor on its site with ``gear = (0, 0, 1, 0, 0, κ·spin)``:
    control ``u`` (N) gives the thrust ``u`` along the rotor axis and the yaw reaction torque
    ``κ·spin·u`` about it, ``ctrlrange`` at the thrust limits.  RK4 at ``timestep`` (default
    the simulator's 200 Hz controller period), gravity ``-g z``.
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np

from .assembly import Assembly

__all__ = ["mjcf_text", "urdf_text", "DEFAULT_TIMESTEP"]

#: MJCF integration step, s: the controller period of ``simulate`` (200 Hz).
DEFAULT_TIMESTEP = 0.005
#: Thickness of the rotor disks and radius of the outline's edges drawn in the files, m (visual only).
_DISK_THICKNESS = 0.005
_EDGE_RADIUS = 0.004


def _n(x) -> str:
    """A float as its shortest round-trip decimal text."""
    return repr(float(x))


def _v(values) -> str:
    return " ".join(_n(x) for x in np.asarray(values, dtype=float).ravel())


def _inertia_attrs(J: np.ndarray) -> str:
    return (
        f'ixx="{_n(J[0, 0])}" ixy="{_n(J[0, 1])}" ixz="{_n(J[0, 2])}" '
        f'iyy="{_n(J[1, 1])}" iyz="{_n(J[1, 2])}" izz="{_n(J[2, 2])}"'
    )


def _fixed_joint(name: str, parent: str, child: str, xyz, yaw: float = 0.0) -> str:
    return (
        f'  <joint name="{name}" type="fixed">\n'
        f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{_v(xyz)}" rpy="0.0 0.0 {_n(yaw)}"/>\n'
        "  </joint>\n"
    )


def urdf_text(asm: Assembly, name: str | None = None) -> str:
    """``assembly.urdf`` of an assembly (module docstring)."""
    robot = name or f"{asm.name}-{asm.n_modules}-modules"
    out = [
        '<?xml version="1.0"?>\n',
        "<!-- casadi-codesign export: the assembly as one rigid body; SI units; frame of link 'body' is O\n"
        "     (payload outline centroid, z up).  Fields: docs/export.md of casadi-codesign. -->\n",
        f"<robot name={quoteattr(robot)}>\n",
        '  <link name="body"/>\n',
        '  <link name="payload">\n    <inertial>\n'
        f'      <origin xyz="{_v(asm.payload_com)}" rpy="0.0 0.0 0.0"/>\n'
        f'      <mass value="{_n(asm.payload_mass)}"/>\n'
        f"      <inertia {_inertia_attrs(asm.payload_inertia)}/>\n    </inertial>\n  </link>\n",
        _fixed_joint("payload_joint", "body", "payload", np.zeros(3)),
    ]
    Jq = np.diag(asm.module_inertia)
    for i in range(asm.n_modules):
        out.append(
            f'  <link name="module_{i}">\n    <inertial>\n      <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>\n'
            f'      <mass value="{_n(asm.module_mass)}"/>\n      <inertia {_inertia_attrs(Jq)}/>\n'
            "    </inertial>\n  </link>\n"
        )
        out.append(_fixed_joint(f"module_{i}_joint", "body", f"module_{i}", asm.module_centres[i], asm.module_yaw[i]))
        for j, k in enumerate(np.flatnonzero(asm.rotor_module == i)):
            out.append(
                f"  <!-- rotor {k}: spin {int(asm.spin[k]):+d}, yaw drag {_n(asm.yaw_drag)} m, thrust "
                f"{_n(asm.thrust_min)} .. {_n(asm.thrust_max)} N along +z -->\n"
                f'  <link name="rotor_{k}">\n    <visual>\n      <geometry>'
                f'<cylinder radius="{_n(asm.propeller_radius)}" length="{_n(_DISK_THICKNESS)}"/></geometry>\n'
                "    </visual>\n  </link>\n"
            )
            out.append(_fixed_joint(f"rotor_{k}_joint", f"module_{i}", f"rotor_{k}", asm.rotor_local[j]))
    out.append("</robot>\n")
    return "".join(out)


def _outline_geoms(asm: Assembly) -> list[str]:
    pts = asm.payload_outline
    nxt = np.roll(pts, -1, axis=0)
    return [
        f'      <geom name="payload_edge_{e}" type="capsule" size="{_n(_EDGE_RADIUS)}" '
        f'fromto="{_n(a[0])} {_n(a[1])} 0.0 {_n(b[0])} {_n(b[1])} 0.0" rgba="0.6 0.6 0.6 1"/>\n'
        for e, (a, b) in enumerate(zip(pts, nxt))
    ]


def mjcf_text(asm: Assembly, timestep: float = DEFAULT_TIMESTEP, name: str | None = None) -> str:
    """``assembly.xml`` (MuJoCo MJCF) of an assembly (module docstring)."""
    model = name or f"{asm.name}-{asm.n_modules}-modules"
    J = asm.inertia_com
    full = [J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]]
    out = [
        "<!-- casadi-codesign export: the assembly as one free rigid body; SI units; body frame O (payload\n"
        "     outline centroid, z up); one motor per rotor: thrust along the rotor axis and yaw reaction\n"
        "     kappa*spin*thrust.  Fields: docs/export.md of casadi-codesign. -->\n",
        f"<mujoco model={quoteattr(model)}>\n",
        '  <compiler angle="radian" inertiafromgeom="false"/>\n',
        f'  <option timestep="{_n(timestep)}" integrator="RK4" gravity="0.0 0.0 {_n(-asm.gravity)}">\n',
        '    <flag contact="disable"/>\n  </option>\n',
        '  <default>\n    <geom contype="0" conaffinity="0" group="1"/>\n  </default>\n',
        "  <worldbody>\n",
        '    <body name="assembly" pos="0.0 0.0 0.0">\n',
        '      <freejoint name="root"/>\n',
        f'      <inertial pos="{_v(asm.com)}" mass="{_n(asm.mass)}" fullinertia="{_v(full)}"/>\n',
        '      <site name="origin" pos="0.0 0.0 0.0" size="0.01"/>\n',
        '      <site name="com" pos="' + _v(asm.com) + '" size="0.01" rgba="1 0 0 1"/>\n',
        *_outline_geoms(asm),
    ]
    for i in range(asm.n_modules):
        c = asm.module_centres[i]
        out.append(
            f'      <geom name="module_{i}" type="cylinder" size="0.03 0.02" pos="{_v(c)}" rgba="0.2 0.2 0.2 1"/>\n'
        )
    for k in range(asm.n_rotors):
        colour = "0.2 0.4 0.9 0.5" if asm.spin[k] > 0 else "0.2 0.8 0.3 0.5"
        out.append(
            f'      <site name="rotor_{k}" type="cylinder" pos="{_v(asm.rotor_positions[k])}" '
            f'size="{_n(asm.propeller_radius)} {_n(_DISK_THICKNESS / 2)}" rgba="{colour}"/>\n'
        )
    out += ["    </body>\n", "  </worldbody>\n", "  <actuator>\n"]
    for k in range(asm.n_rotors):
        out.append(
            f'    <motor name="rotor_{k}" site="rotor_{k}" gear="0.0 0.0 1.0 0.0 0.0 {_n(asm.yaw_drag * asm.spin[k])}" '
            f'ctrllimited="true" ctrlrange="{_n(asm.thrust_min)} {_n(asm.thrust_max)}"/>\n'
        )
    out += ["  </actuator>\n", "</mujoco>\n"]
    return "".join(out)
