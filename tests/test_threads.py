"""Thread limits of the searches: BLAS pools, CasADi's bundled OpenBLAS included."""

from __future__ import annotations

from pathlib import Path

import casadi

from casadi_codesign import threads


def test_single_threaded_blas_limits_casadis_bundled_openblas_and_restores_it():
    lib = threads._casadi_openblas()
    shipped = (Path(casadi.__file__).parent / "libcasadi-tp-openblas.so.0").exists()
    assert (lib is not None) == shipped
    if lib is None:  # a CasADi build without its own OpenBLAS: nothing to limit
        return
    original = lib.openblas_get_num_threads()
    lib.openblas_set_num_threads(2)
    try:
        with threads.single_threaded_blas():
            assert lib.openblas_get_num_threads() == 1
            with threads.single_threaded_blas():  # nested blocks restore their own setting
                assert lib.openblas_get_num_threads() == 1
            assert lib.openblas_get_num_threads() == 1
        assert lib.openblas_get_num_threads() == 2
    finally:
        lib.openblas_set_num_threads(original)
