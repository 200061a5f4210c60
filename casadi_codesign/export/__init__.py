"""Export bundles: a design as files for flight stacks and simulators (YAML/JSON record, URDF, MuJoCo MJCF).

:func:`export_design` writes, for a design file of ``optimize --json`` or ``evaluate --json``,
``design.yaml``/``design.json`` (geometry, mass properties, conventions, gain, mixer, noise
model, predicted rotor spread), ``assembly.urdf`` and ``assembly.xml`` (docs/export.md).
:mod:`.assembly` holds the parts of a design, :mod:`.record` the design record,
:mod:`.robot_files` the URDF and MJCF texts, :mod:`.bundle` the writing.
"""

from .assembly import Assembly, assembly_of, inertia_about_point
from .bundle import BUNDLE_FILES, bundle_texts, export_design
from .record import EXPORT_FORMAT, design_record
from .robot_files import mjcf_text, urdf_text

__all__ = [
    "Assembly",
    "BUNDLE_FILES",
    "EXPORT_FORMAT",
    "assembly_of",
    "bundle_texts",
    "design_record",
    "export_design",
    "inertia_about_point",
    "mjcf_text",
    "urdf_text",
]
