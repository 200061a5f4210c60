r"""Payload geometry: the outline curve :math:`\Gamma`, mass properties and attachment rays.

Conventions
-----------
* Every payload lives in its **payload frame**: origin ``O`` at the area centroid of
  the outline :math:`\Gamma` (the paper's "centroid of the payload shape"), ``x``/``y``
  in the mid-plane, ``z`` up.  For a prism ``O`` is also the payload's centre of
  mass; for a mesh, ``O`` sits on the mid-plane through the mesh centre of mass and
  the payload's own centre of mass is stored as :attr:`Payload.com` (usually
  ``[0, 0, 0]`` for extrusions, not for arbitrary meshes).
* The outline is stored counter-clockwise, closing vertex not repeated.
* The attachment angle :math:`\theta_i` is the polar angle, about ``O``, of a ray
  from ``O``.  The attachment point is where that ray meets :math:`\Gamma`.  A ray
  can meet :math:`\Gamma` several times when the payload is not star-shaped about
  ``O`` (a T, a U, a deep notch): the package takes the **outermost** crossing, so the
  attachment point is always on the outer skin.  That does not keep the module out of
  a notch: a module whose ray crosses a notch's mouth sits over it with rotors over
  the payload.  Whether a layout's rotors clear the payload is decided by the keep-out
  check (:mod:`casadi_codesign.vehicle.keepout`), which every formulation enforces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomllib

from ..errors import GeometryError, ParameterError, PayloadFileError
from .fields import check_payload_fields, check_regular_file, read_mesh
from .sections import one_piece_section

__all__ = [
    "Payload",
    "polygon_area_moments",
    "ray_exit_distance",
    "load_payload_file",
    "PAYLOAD_SIZE_RANGE",
    "PAYLOAD_MASS_RANGE",
]

#: Two attachment rays closer than this (rad) to an edge direction are treated as parallel.
_PARALLEL_TOL = 1e-12


def polygon_area_moments(vertices: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    r"""Area, centroid and central second moments of a simple polygon.

    Parameters
    ----------
    vertices : ndarray, shape (n, 2)
        Counter-clockwise vertices, metres.

    Returns
    -------
    area : float
        :math:`A` in m².
    centroid : ndarray, shape (2,)
        Area centroid, metres.
    moments : ndarray, shape (3,)
        :math:`[\int y^2 dA, \int x^2 dA, \int xy\, dA]` about the centroid, m⁴
        (Green's theorem, exact for polygons).
    """
    x, y = vertices[:, 0], vertices[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    cx = ((x + xn) * cross).sum() / (6.0 * area)
    cy = ((y + yn) * cross).sum() / (6.0 * area)
    # Central moments: shift to the centroid first (better conditioned).
    x, xn, y, yn = x - cx, xn - cx, y - cy, yn - cy
    cross = x * yn - xn * y
    iyy_area = (cross * (y * y + y * yn + yn * yn)).sum() / 12.0
    ixx_area = (cross * (x * x + x * xn + xn * xn)).sum() / 12.0
    ixy_area = (cross * (x * yn + 2 * x * y + 2 * xn * yn + xn * y)).sum() / 24.0
    return float(area), np.array([cx, cy]), np.array([iyy_area, ixx_area, ixy_area])


def ray_exit_distance(theta: np.ndarray | float, outline: np.ndarray) -> np.ndarray:
    r"""Distance from ``O`` to the outermost crossing of the ray at angle ``theta`` with the outline.

    Parameters
    ----------
    theta : float or ndarray, shape (k,)
        Ray angles, radians, about the payload-frame origin.
    outline : ndarray, shape (n, 2)
        Closed polygon (closing vertex not repeated), metres, containing the origin.

    Returns
    -------
    ndarray, shape (k,)
        Distances in metres.  For each edge ``a → b`` the ray :math:`t\,d` meets it at
        :math:`t = (a \times e)/(d \times e)`, :math:`s = (a \times d)/(d \times e)`
        with :math:`e = b - a`; the crossing counts when :math:`0 \le s \le 1` and
        :math:`t > 0`.  The largest such :math:`t` is returned.
    """
    theta = np.atleast_1d(np.asarray(theta, dtype=float))
    a = outline
    e = np.roll(outline, -1, axis=0) - outline
    dx, dy = np.cos(theta)[:, None], np.sin(theta)[:, None]
    denom = dx * e[None, :, 1] - dy * e[None, :, 0]
    ok = np.abs(denom) > _PARALLEL_TOL
    safe = np.where(ok, denom, 1.0)
    t = (a[None, :, 0] * e[None, :, 1] - a[None, :, 1] * e[None, :, 0]) / safe
    s = (a[None, :, 0] * dy - a[None, :, 1] * dx) / safe
    valid = ok & (s >= -1e-12) & (s <= 1 + 1e-12) & (t > 0)
    dist = np.where(valid, t, -np.inf).max(axis=1)
    if not np.all(np.isfinite(dist)):
        bad = theta[~np.isfinite(dist)]
        raise GeometryError(
            f"the attachment ray at theta={bad[0]:.6g} rad meets no edge of the outline; "
            "the payload-frame origin must lie inside the outline"
        )
    return dist


def _check_positive(name: str, value: float, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number in {unit}, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ParameterError(f"{name} must be positive and finite ({unit}), got {value!r}")
    return v


#: Accepted payload sizes: the largest distance from the outline centroid to a vertex, m.
#: Below 1 cm the modules (about 0.25 m across) dwarf the payload.  The facet QPs and the
#: closed form drift apart as the payload grows (worst relative difference over random
#: layouts, N = 3, 4, 8: 2e-13 at 2 m, 2e-8 at 10 m, 4e-7 at 14 m, 3.5e-6 at 20 m:
#: double precision and the QP solver's tolerances), so results beyond 10 m would not
#: be reliable.
PAYLOAD_SIZE_RANGE = (0.01, 10.0)
#: Accepted payload masses, kg (a gram to ten tonnes: beyond, no module count in reach hovers).
PAYLOAD_MASS_RANGE = (1e-3, 1e4)
#: Largest accepted payload thickness, m (same bound as the size).
MAX_THICKNESS = 10.0
#: Sine of the angle below which three consecutive vertices are collinear.
_COLLINEAR_SIN = 1e-9


def _check_range(name: str, value: float, bounds: tuple[float, float], unit: str, hint: str = "") -> float:
    lo, hi = bounds
    if not lo <= value <= hi:
        raise ParameterError(
            f"{name} {value:.6g} {unit} is outside the range this model and its solvers handle "
            f"[{lo:g}, {hi:g}] {unit}" + (f"; {hint}" if hint else "")
        )
    return value


def _clean_outline(vertices, what: str) -> tuple[np.ndarray, tuple[str, ...]]:
    """Validate a polygon; return it counter-clockwise, cleaned, and what was cleaned.

    Dropped, and reported in the notes: a repeated closing vertex, repeated
    consecutive vertices, and vertices on a straight edge (collinear with their
    neighbours).  Refused with the reason: fewer than 3 distinct vertices, zero area
    (all vertices on one line), an edge that doubles back on itself (a zero-width
    spike), crossing or touching edges.
    """
    import shapely

    try:
        v = np.asarray(vertices, dtype=float)
    except (TypeError, ValueError):
        raise GeometryError(f"{what}: vertices must be a list of [x, y] pairs in metres") from None
    if v.ndim != 2 or v.shape[1] != 2:
        raise GeometryError(f"{what}: vertices must have shape (n, 2) ([x, y] pairs, metres); got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise GeometryError(f"{what}: vertices contain NaN or infinity")
    notes: list[str] = []
    scale = float(np.max(np.ptp(v, axis=0))) if len(v) else 0.0
    same = 1e-12 * max(scale, 1.0)
    if len(v) > 1 and np.linalg.norm(v[0] - v[-1]) <= same:
        v = v[:-1]
        notes.append("dropped the repeated closing vertex (the outline is closed implicitly)")
    keep = np.linalg.norm(v - np.roll(v, 1, axis=0), axis=1) > same if len(v) > 1 else np.ones(len(v), bool)
    if len(v) > 1 and not keep.any():
        keep[0] = True
    if not keep.all():
        notes.append(f"dropped {int((~keep).sum())} repeated consecutive vertex(es)")
        v = v[keep]
    if len(v) < 3:
        raise GeometryError(f"{what}: a polygon needs at least 3 distinct vertices, got {len(v)}")
    sv = np.linalg.svd(v - v.mean(axis=0), compute_uv=False)
    if sv[-1] <= 1e-9 * sv[0]:  # every vertex on one line (a zero-area shoelace alone may be a bow tie)
        raise GeometryError(f"{what}: the outline is degenerate: its {len(v)} vertices lie on one line (zero area)")
    on_edge = 0
    while len(v) >= 3:
        prev, nxt = np.roll(v, 1, axis=0), np.roll(v, -1, axis=0)
        e1, e2 = v - prev, nxt - v
        cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        dot = np.sum(e1 * e2, axis=1)
        lens = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
        collinear = np.abs(cross) <= _COLLINEAR_SIN * lens
        spikes = np.flatnonzero(collinear & (dot < 0))
        if spikes.size:
            k = int(spikes[0])
            raise GeometryError(
                f"{what}: the outline doubles back on itself at vertex {v[k].tolist()} (a zero-width spike); "
                "list the vertices in order around the boundary"
            )
        idx = np.flatnonzero(collinear)
        if not idx.size:
            break
        v = np.delete(v, idx[0], axis=0)  # one at a time: removing a vertex changes its neighbours
        on_edge += 1
    if on_edge:
        notes.append(f"dropped {on_edge} vertex(es) lying on a straight edge between their neighbours")
    if len(v) < 3:
        raise GeometryError(f"{what}: the outline is degenerate: its vertices lie on one line (zero area)")
    poly = shapely.Polygon(v)
    if not poly.is_valid:
        reason = shapely.is_valid_reason(poly)
        raise GeometryError(
            f"{what}: the outline is not a simple polygon ({reason}); "
            "list the vertices in order around the boundary without crossing edges"
        )
    if poly.area <= 1e-9 * scale**2:
        raise GeometryError(f"{what}: the outline is degenerate (area {poly.area:.3g} m²)")
    if not poly.exterior.is_ccw:
        v = v[::-1]
    return v, tuple(notes)


@dataclass(frozen=True, eq=False)
class Payload:
    r"""A rigid payload: outline :math:`\Gamma`, mass properties, and where they came from.

    Use :meth:`from_polygon` (right prism of uniform density) or :meth:`from_mesh`
    (closed triangle mesh) rather than the constructor.

    Attributes
    ----------
    name : str
        Label used in reports.
    outline : ndarray, shape (n, 2)
        :math:`\Gamma` in the payload frame (origin at its area centroid), metres, CCW.
    mass : float
        Payload mass, kg.
    com : ndarray, shape (3,)
        Payload centre of mass in the payload frame, metres.
    inertia : ndarray, shape (3, 3)
        Payload inertia tensor about its own centre of mass, kg·m².
    thickness : float
        Prism thickness (mesh: extent in z), metres; used for the inertia of a prism
        and for drawing.
    origin : ndarray, shape (2,)
        Where ``O`` lies in the coordinates the user gave, metres (for the record).
    source : str
        ``"polygon"``, a preset name, or the mesh file path.
    cleaning : tuple of str
        What was dropped from the given outline (repeated closing vertex, repeated
        vertices, vertices on a straight edge); empty when it was used as given.
    """

    name: str
    outline: np.ndarray
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    thickness: float
    origin: np.ndarray = field(default_factory=lambda: np.zeros(2))
    source: str = "polygon"
    cleaning: tuple = ()

    def __post_init__(self) -> None:
        # The constructor refuses what from_polygon, from_mesh and the command line refuse.
        check_payload_fields(self)
        _check_positive("payload mass", self.mass, "kg")
        _check_range(f"payload {self.name!r} mass", self.mass, PAYLOAD_MASS_RANGE, "kg")
        for arr in (self.outline, self.com, self.inertia, self.origin):
            arr.setflags(write=False)
        object.__setattr__(self, "cleaning", tuple(self.cleaning))

    def _check_ranges(self) -> None:
        """Refuse sizes and masses outside :data:`PAYLOAD_SIZE_RANGE`, :data:`PAYLOAD_MASS_RANGE`."""
        size = float(np.max(np.linalg.norm(self.outline, axis=1)))
        _check_range(
            f"payload {self.name!r} size (largest centroid-to-vertex distance)",
            size,
            PAYLOAD_SIZE_RANGE,
            "m",
            "coordinates are metres (millimetres divided by 1000)",
        )
        _check_range(f"payload {self.name!r} thickness", self.thickness, (0.0, MAX_THICKNESS), "m")
        _check_range(f"payload {self.name!r} mass", self.mass, PAYLOAD_MASS_RANGE, "kg")

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_polygon(
        cls, vertices, thickness: float, mass: float, name: str = "polygon", source: str = "polygon"
    ) -> Payload:
        r"""Right prism of uniform density over a simple polygon (convex or concave).

        Parameters
        ----------
        vertices : array_like, shape (n, 2)
            Polygon vertices in metres, either winding, any origin.
        thickness : float
            Prism height, metres.
        mass : float
            Payload mass, kg.

        Notes
        -----
        With density :math:`\rho = m/(A t)` the inertia about the centre of mass is
        :math:`I_{xx} = \rho t \int y^2 dA + m t^2/12`,
        :math:`I_{yy} = \rho t \int x^2 dA + m t^2/12`,
        :math:`I_{zz} = \rho t \int (x^2+y^2) dA`, :math:`I_{xy} = -\rho t \int xy\,dA`.
        """
        thickness = _check_positive("payload thickness", thickness, "m")
        mass = _check_positive("payload mass", mass, "kg")
        v, notes = _clean_outline(vertices, f"payload {name!r}")
        area, centroid, (iy2, ix2, ixy) = polygon_area_moments(v)
        sigma = mass / area  # areal density, kg/m²
        inertia = np.array(
            [
                [sigma * iy2 + mass * thickness**2 / 12.0, -sigma * ixy, 0.0],
                [-sigma * ixy, sigma * ix2 + mass * thickness**2 / 12.0, 0.0],
                [0.0, 0.0, sigma * (ix2 + iy2)],
            ]
        )
        payload = cls(
            name=str(name),
            outline=v - centroid,
            mass=mass,
            com=np.zeros(3),
            inertia=inertia,
            thickness=thickness,
            origin=centroid,
            source=source,
            cleaning=notes,
        )
        payload._check_ranges()
        payload._check_origin_inside()
        return payload

    @classmethod
    def from_mesh(cls, path: str | Path, mass: float, name: str | None = None) -> Payload:
        r"""Closed triangle mesh (STL, OBJ, PLY, ...) of uniform density.

        Mass properties come from trimesh with density ``mass / volume``.  The curve
        :math:`\Gamma` is the section of the mesh by the horizontal plane through its
        centre of mass (the mid-plane for extrusions), as one connected piece under the
        vertex limit (:func:`.sections.one_piece_section`: several pieces are refused).
        """
        import shapely
        import shapely.ops
        import trimesh

        mass = _check_positive("payload mass", mass, "kg")
        path = Path(path)
        mesh = read_mesh(path)
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise PayloadFileError(f"mesh {str(path)!r} holds no triangles")
        if not mesh.is_watertight:
            raise GeometryError(
                f"mesh {str(path)!r} is not watertight (open boundary or holes), so its "
                "volume and inertia are undefined; close it (e.g. trimesh.repair.fill_holes) "
                "and try again"
            )
        if mesh.volume <= 0:
            mesh.invert()
        if mesh.volume <= 0:
            raise GeometryError(f"mesh {str(path)!r} encloses no volume")
        mesh.density = mass / mesh.volume
        com = np.asarray(mesh.center_mass, dtype=float)
        inertia = np.asarray(mesh.moment_inertia, dtype=float)
        lines = trimesh.intersections.mesh_plane(mesh, plane_normal=[0, 0, 1], plane_origin=com)
        # Adjacent faces interpolate their shared edge separately: snap to 1 nm so the
        # segments join, and node them with a union before polygonizing.
        segments = [shapely.LineString(np.round(seg[:, :2], 9)) for seg in lines]
        polygons = list(shapely.ops.polygonize(shapely.union_all(segments))) if segments else []
        if not polygons:
            raise GeometryError(f"mesh {str(path)!r}: the mid-plane section is empty")
        poly, notes = one_piece_section(polygons, f"mesh {str(path)!r}")
        v, cleaned = _clean_outline(np.asarray(poly.exterior.coords)[:-1], f"mesh {str(path)!r} section")
        notes += list(cleaned)
        area, centroid, _ = polygon_area_moments(v)
        zmin, zmax = mesh.bounds[:, 2]
        payload = cls(
            name=name or path.stem,
            outline=v - centroid,
            mass=mass,
            com=com - np.array([centroid[0], centroid[1], com[2]]),
            inertia=inertia,
            thickness=float(zmax - zmin),
            origin=centroid,
            source=str(path),
            cleaning=tuple(notes),
        )
        payload._check_ranges()
        payload._check_origin_inside()
        return payload

    # ------------------------------------------------------------------ helpers
    def _check_origin_inside(self) -> None:
        import shapely

        if not shapely.Polygon(self.outline).contains(shapely.Point(0.0, 0.0)):
            raise GeometryError(
                f"payload {self.name!r}: the centroid of its outline lies outside the outline, "
                "so attachment rays from it are undefined in some directions"
            )

    def with_mass(self, mass: float) -> Payload:
        """The same shape with another mass (inertia scaled with the density), kg."""
        mass = _check_positive("payload mass", mass, "kg")
        _check_range(f"payload {self.name!r} mass", mass, PAYLOAD_MASS_RANGE, "kg")
        k = mass / self.mass
        return Payload(
            self.name,
            self.outline.copy(),
            mass,
            self.com.copy(),
            self.inertia * k,
            self.thickness,
            self.origin.copy(),
            self.source,
            self.cleaning,
        )

    @property
    def area(self) -> float:
        """Area enclosed by :math:`\\Gamma`, m²."""
        return polygon_area_moments(self.outline)[0]

    def attachment_points(self, theta) -> np.ndarray:
        """Attachment points on :math:`\\Gamma` for angles ``theta`` (rad), shape (k, 2), metres."""
        theta = np.atleast_1d(np.asarray(theta, dtype=float))
        r = ray_exit_distance(theta, self.outline)
        return np.column_stack([r * np.cos(theta), r * np.sin(theta)])

    def describe(self) -> dict:
        """JSON-ready summary (SI units)."""
        return {
            "name": self.name,
            "source": self.source,
            "mass": self.mass,
            "thickness": self.thickness,
            "area": self.area,
            "outline": self.outline.tolist(),
            "com": self.com.tolist(),
            "inertia": self.inertia.tolist(),
            "cleaning": list(self.cleaning),
        }


_PAYLOAD_KEYS = {"name", "vertices", "thickness", "mass", "mesh"}


def load_payload_file(path: str | Path, mass: float | None = None) -> tuple[Payload, int | None]:
    """Read a payload TOML file.

    The file has one ``[payload]`` table with ``name``, ``vertices`` (``[[x, y], ...]``,
    metres), ``thickness`` (m) and ``mass`` (kg); or ``mesh = "part.stl"`` (relative to
    the TOML file) with ``mass``.  An optional ``modules = N`` sets the default module
    count.  Unknown keys are errors.

    Returns
    -------
    payload : Payload
    modules : int or None
        The file's ``modules`` entry, if any.
    """
    path = Path(path)
    check_regular_file(path, "payload file")
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise PayloadFileError(f"payload file {str(path)!r} does not exist") from None
    except IsADirectoryError:
        raise PayloadFileError(f"payload file {str(path)!r} is a folder, not a file") from None
    except PermissionError:
        raise PayloadFileError(f"payload file {str(path)!r} cannot be read (permission denied)") from None
    except UnicodeDecodeError:
        raise PayloadFileError(f"payload file {str(path)!r} is not a text (UTF-8 TOML) file") from None
    except tomllib.TOMLDecodeError as exc:
        raise PayloadFileError(f"payload file {str(path)!r} is not valid TOML: {exc}") from None
    # [uncertainty] describes an uncertain payload (casadi_codesign.payload.uncertainty reads it).
    unknown_top = set(data) - {"payload", "uncertainty"}
    if unknown_top or "payload" not in data:
        raise PayloadFileError(
            f"payload file {str(path)!r} must hold one [payload] table"
            + (f"; unknown top-level keys {sorted(unknown_top)}" if unknown_top else "")
        )
    table = data["payload"]
    if not isinstance(table, dict):
        raise PayloadFileError(f"payload file {str(path)!r}: payload must be a [payload] table, got {table!r}")
    modules = table.pop("modules", None)
    unknown = set(table) - _PAYLOAD_KEYS
    if unknown:
        raise PayloadFileError(
            f"payload file {str(path)!r}: unknown key(s) {sorted(unknown)} in [payload]; "
            f"valid keys are {sorted(_PAYLOAD_KEYS | {'modules'})}"
        )
    if modules is not None and (not isinstance(modules, int) or isinstance(modules, bool) or modules < 1):
        raise PayloadFileError(
            f"payload file {str(path)!r}: modules must be a positive integer (the default number of "
            f"modules), got {modules!r}"
        )
    file_mass = table.get("mass", mass)
    if mass is not None:
        file_mass = mass
    if file_mass is None:
        raise PayloadFileError(f"payload file {str(path)!r}: [payload] needs mass = <kg>")
    for key, kind, what in (
        ("mass", (int, float), "a number of kg"),
        ("thickness", (int, float), "a number of m"),
        ("name", str, "a string"),
        ("mesh", str, "a file name (string)"),
        ("vertices", list, "a list of [x, y] pairs in metres"),
    ):
        if key in table and (not isinstance(table[key], kind) or isinstance(table[key], bool)):
            raise PayloadFileError(f"payload file {str(path)!r}: {key} must be {what}, got {table[key]!r}")
    name = table.get("name", path.stem)
    if "mesh" in table:
        mesh_path = (path.parent / table["mesh"]).resolve()
        return Payload.from_mesh(mesh_path, file_mass, name=name), modules
    for key in ("vertices", "thickness"):
        if key not in table:
            raise PayloadFileError(f"payload file {str(path)!r}: [payload] needs {key} (or mesh)")
    return (
        Payload.from_polygon(table["vertices"], table["thickness"], file_mass, name=name, source=str(path)),
        modules,
    )
