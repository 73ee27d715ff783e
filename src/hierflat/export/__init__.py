"""Export a designed hierarchy for an embedded target, and test it in the loop.

* :func:`export_c` writes self-contained C99 (``NAME.h``, ``NAME.c``, a Makefile, a CMakeLists.txt and a
  README with every array entry) and checks it against the Python controller with the system C compiler;
* :func:`software_in_the_loop` flies a plant with the exported C controller at a fixed rate (sample and
  hold) and reports how far the run moved from the continuous-time one and whether bound (7) held.

From the command line: ``hierflat export c SCENARIO --scenario NAME --out DIR``.
"""

from .c import C_FLAGS, EQUAL_RTOL, CExport, CLibrary, ExportCheck, build_c, export_c, find_compiler
from .sil import SILResult, software_in_the_loop

__all__ = [
    "export_c",
    "CExport",
    "CLibrary",
    "ExportCheck",
    "build_c",
    "find_compiler",
    "software_in_the_loop",
    "SILResult",
    "EQUAL_RTOL",
    "C_FLAGS",
]
