"""The compiled-function cache: a second use loads the library instead of compiling; a changed
expression gets its own library; the loaded function gives the symbolic function's numbers."""

import casadi as ca
import numpy as np
import pytest

from kinematics import compiled
from kinematics.compiled import BatchedFunction, build_function, compile_function


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CTXREWARD_CACHE", str(tmp_path))
    if compiled.compiler() is None:
        pytest.skip("no C compiler on this machine")
    return tmp_path


def function(scale: float) -> ca.Function:
    x = ca.SX.sym("x", 3)
    return build_function("probe_test", [x], [scale * ca.sin(x) * ca.dot(x, x)], ["x"], ["y"])


def test_second_use_loads_without_compiling(cache, monkeypatch):
    x = np.random.default_rng(0).normal(size=(500, 3))
    first = BatchedFunction(function(2.0))(x)[0]
    libraries = list(cache.glob("probe_test-*.so"))
    assert len(libraries) == 1
    np.testing.assert_allclose(first, 2.0 * np.sin(x) * np.sum(x * x, axis=1, keepdims=True), rtol=1e-15)

    def no_compiler(*args, **kwargs):
        raise AssertionError("compiled again although the library is in the cache")

    monkeypatch.setattr(compiled.subprocess, "run", no_compiler)
    second = BatchedFunction(function(2.0))(x)[0]
    np.testing.assert_array_equal(first, second)
    with pytest.raises(AssertionError, match="compiled again"):
        compile_function(function(3.0))  # another expression: not in the cache


def test_changed_expression_gets_its_own_library(cache):
    a, b = compile_function(function(2.0)), compile_function(function(3.0))
    assert len(list(cache.glob("probe_test-*.so"))) == 2
    assert float(a(np.ones(3))[0]) * 3 == pytest.approx(float(b(np.ones(3))[0]) * 2)
    assert not list(cache.glob(".build-*")), "the build folder is removed"


def test_threaded_batches_give_the_serial_numbers(cache):
    x = np.random.default_rng(1).normal(size=(1000, 3))
    serial = BatchedFunction(function(2.0))(x)[0]
    threaded = BatchedFunction(function(2.0), threaded=True)
    for threads in (1, 2, 3):
        np.testing.assert_array_equal(serial, threaded(x, threads=threads)[0])
    assert sorted(threads for _, threads in threaded._evaluators) == [1, 2, 3]  # one mapped function per thread count


def test_a_damaged_library_is_built_again(cache):
    x = np.random.default_rng(2).normal(size=(50, 3))
    first = BatchedFunction(function(2.0))(x)[0]
    (library,) = cache.glob("probe_test-*.so")
    library.unlink()  # a new file, not the loaded one overwritten in place
    library.write_bytes(b"not a shared library")
    np.testing.assert_array_equal(BatchedFunction(function(2.0))(x)[0], first)
    assert library.stat().st_size > 1000  # replaced by a fresh build


def test_an_unwritable_cache_falls_back_to_a_temporary_folder(cache, monkeypatch, tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("a file where the cache folder should be")
    monkeypatch.setenv("CTXREWARD_CACHE", str(blocked / "cache"))
    monkeypatch.setattr(compiled, "_fallback_directory", lambda: tmp_path / "fallback")
    x = np.ones((4, 3))
    np.testing.assert_allclose(BatchedFunction(function(2.0))(x)[0], 2.0 * np.sin(x) * 3.0)
    assert list((tmp_path / "fallback").glob("probe_test-*.so"))


def test_a_compiler_that_fails_leaves_the_virtual_machine(cache, monkeypatch):
    monkeypatch.setattr(compiled, "compiler", lambda: "false")  # a "compiler" that always fails
    with pytest.warns(UserWarning, match="virtual machine"):
        f = BatchedFunction(function(2.0))
    x = np.ones((3, 3))
    np.testing.assert_allclose(f(x)[0], 2.0 * np.sin(x) * 3.0)
    assert not list(cache.glob("probe_test-*.so"))


def test_a_function_named_after_any_number_is_built():
    """Names made from an arc parameter (s = 1.55 → 6.2 points, or 4e-300) are valid CasADi names,
    distinct for distinct numbers, and unchanged where they were valid already."""
    import casadi as ca

    from kinematics.compiled import build_function, function_name

    x = ca.SX.sym("x")
    names = [build_function(f"probe_{value:g}", [x], [2 * x], ["x"], ["y"]).name() for value in (6.2, 4e-300, 6, 62)]
    assert names == ["probe_6_2", "probe_4e_300", "probe_6", "probe_62"] and len(set(names)) == 4
    assert function_name("tip_rollout_3_3_4_1_2_12") == "tip_rollout_3_3_4_1_2_12"
