"""The exported C controller compiled with the system compiler and loaded with ctypes
(tests/test_export.py, tests/test_unicycle.py)."""

from __future__ import annotations

import ctypes
import shutil
import subprocess

CC = shutil.which("gcc") or shutil.which("cc")
DP = ctypes.POINTER(ctypes.c_double)


def load_controller(tmp_path, d, name: str = "polyplan_controller"):
    """``d``'s C export compiled into a shared library: the function ``name`` (CasADi's
    calling convention: arguments, results, integer and real work arrays, memory), its
    work arrays, and the exported files."""
    files = d.export(tmp_path, format="c", name=name)
    lib = tmp_path / f"lib{name}.so"
    subprocess.run([CC, "-O2", "-ffp-contract=off", "-shared", "-fPIC", "-o", str(lib),
                    str(files[0]), "-lm"], check=True, capture_output=True)
    so = ctypes.CDLL(str(lib))
    fn = getattr(so, name)
    fn.argtypes = [ctypes.POINTER(DP), ctypes.POINTER(DP), ctypes.POINTER(ctypes.c_longlong),
                   DP, ctypes.c_int]
    fn.restype = ctypes.c_int
    sizes = [ctypes.c_longlong() for _ in range(4)]
    getattr(so, f"{name}_work")(*[ctypes.byref(s) for s in sizes])
    iw = (ctypes.c_longlong * max(sizes[2].value, 1))()
    w = (ctypes.c_double * max(sizes[3].value, 1))()
    return fn, iw, w, files
