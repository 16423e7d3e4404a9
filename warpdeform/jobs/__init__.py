"""Jobs that run from file to file: ``bake``, ``bind`` (a binding layer) and ``compare``, each a USD stage in
and a layer or report out, with the shared preamble (output checks, Warp start, stage read). The CLI
(``warpdeform.cli``) parses arguments and calls these. Imports every stage package.
"""

from .bake import BakeReport, bake, default_output_path
from .bind import BindReport, bind_layer, default_binding_path
from .compare import SUMMARY_ROWS, compare, format_table

__all__ = [
    "SUMMARY_ROWS",
    "BakeReport",
    "BindReport",
    "bake",
    "bind_layer",
    "compare",
    "default_binding_path",
    "default_output_path",
    "format_table",
]
