"""Jobs that run from file to file: ``bake``, ``bind`` (a binding layer) and ``compare``, each a USD stage in
and a layer or report out, with the shared preamble (output checks, Warp start, stage read). The CLI
(``warpdeform.cli``) parses arguments and calls these. Imports every stage package.
"""

from .bake import BakeReport, bake
from .bind import BindReport, bind_layer
from .common import (
    JobStart,
    check_output_path,
    default_binding_path,
    default_output_path,
    output_beside,
    start_job,
)
from .compare import compare

__all__ = [
    "BakeReport",
    "BindReport",
    "JobStart",
    "bake",
    "bind_layer",
    "check_output_path",
    "compare",
    "default_binding_path",
    "default_output_path",
    "output_beside",
    "start_job",
]
