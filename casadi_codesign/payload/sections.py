"""The outline of a mesh: its mid-plane section as one connected piece, under the vertex limit.

A section of several disjoint pieces (two plates in one file) is refused naming their
count and areas, since the keep-out checks would see only one of them.  A section of
more than :data:`MAX_OUTLINE_VERTICES` vertices (a finely tessellated disk) is
simplified at the least tolerance of :data:`SECTION_TOLERANCES` that brings it under,
and the tolerance is recorded in the payload's cleaning notes.
"""

from __future__ import annotations

from ..errors import GeometryError

__all__ = ["MAX_OUTLINE_VERTICES", "SECTION_TOLERANCES", "one_piece_section"]

#: Most vertices an outline may have: every evaluation and NLP build grows with them
#: (a 20,000-vertex outline took a minute and 2 GB for one evaluation).
MAX_OUTLINE_VERTICES = 256
#: Tolerances tried, in order, to simplify a mesh section above :data:`MAX_OUTLINE_VERTICES`, m.
SECTION_TOLERANCES = (1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2)


def one_piece_section(polygons: list, what: str):
    """``(polygon, notes)``: the one piece of a section given as shapely polygons, simplified if needed.

    Pieces are the polygons not inside another one's shell (the disk inside a hole of a
    plate is not a piece).  Raises :class:`GeometryError` when there are several.
    """
    import shapely

    shells = [shapely.Polygon(p.exterior) for p in polygons]
    pieces = [
        p
        for i, p in enumerate(polygons)
        if not any(
            j != i and shells[j].contains(p.representative_point()) and shells[j].area > p.area
            for j in range(len(polygons))
        )
    ]
    if len(pieces) > 1:
        areas = ", ".join(f"{1e4 * p.area:.4g}" for p in sorted(pieces, key=lambda p: -p.area))
        raise GeometryError(
            f"{what}: the mid-plane section has {len(pieces)} separate pieces (areas {areas} cm²); "
            "a payload needs one connected section: join the parts (or give each part its own payload)"
        )
    poly = shapely.Polygon(pieces[0].exterior).simplify(1e-6, preserve_topology=True)
    notes = []
    n_section = len(poly.exterior.coords) - 1
    for tolerance in SECTION_TOLERANCES:
        if len(poly.exterior.coords) - 1 <= MAX_OUTLINE_VERTICES:
            break
        poly = shapely.Polygon(pieces[0].exterior).simplify(tolerance, preserve_topology=True)
        notes = [
            f"simplified the mid-plane section from {n_section} to {len(poly.exterior.coords) - 1} vertices "
            f"(tolerance {1e3 * tolerance:g} mm, at most {MAX_OUTLINE_VERTICES} vertices)"
        ]
    return poly, notes
