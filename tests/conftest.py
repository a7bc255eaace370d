import atexit
import os
import shutil
import tempfile

# The tests' programs are small: compiling dominates their time, and XLA's CPU backend compiles them
# faster with LLVM's lighter optimisation: a 20-step tank test 20.6 s at the default level, 12.4 s at 1,
# 10.7 s at 0, but level 0 runs the mesh winding numbers 5.5x slower (57 s against 10.4; level 1:
# 13.3 s). The suite on 2 cores: 1331 s at the default level, 842 s at 0, 948 s at 1. XLA's older
# loop emitters (use_fusion_emitters=false) compile faster still: a 20-step tank chunk 7.4 against
# 11.3 s, its float32 gradient 21.7 against 37.5 s, and the suite 681 against 1045 s, measured one
# after the other (jaxlib 0.10.2; on a clean clone 849 and 963 s on one day, 925 s before). The results differ
# from optimised code by reordered sums only. Set
# before jax starts its backend; the notebooks' kernels inherit it. The goldens are recorded the same way.
XLA_TEST_FLAGS = "--xla_backend_optimization_level=1 --xla_cpu_use_fusion_emitters=false"
if XLA_TEST_FLAGS not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + XLA_TEST_FLAGS).strip()

import jax  # noqa: E402
import pytest  # noqa: E402

SHARED = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")


def _run_dir(env, prefix):
    """A directory fresh for this pytest run, shared by its xdist workers, put in ``env`` (whatever
    the user's shell set there): made by the first process that loads this file (the controller,
    before it starts the workers, which inherit it under a name of the tests' own) and removed when
    that process exits."""
    own = "JISPH_TESTS_RUN_" + env
    if not os.environ.get(own):
        path = tempfile.mkdtemp(prefix=prefix)
        atexit.register(shutil.rmtree, path, ignore_errors=True)
        os.environ[own] = path
    os.environ[env] = os.environ[own]
    return os.environ[env]


# Many tests build the same small solver and compile the same programs; XLA's persistent cache, in a
# directory fresh for every pytest run (so no result depends on an earlier run), compiles each once
# for all workers (test_run, test_stability, test_effects: 139 -> 123 s in one process; the suite on
# 2 cores at level 1: 948 s with a cache per worker, 890 s with one for both).
_XLA_CACHE = _run_dir("JISPH_COMPILATION_CACHE", "jisph-tests-xla-")  # also what jisph run takes
jax.config.update("jax_compilation_cache_dir", _XLA_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
# packed fills (jisph.packing) likewise: a fill cached by an earlier run under other compiler settings
# differs in its last bits, and the goldens must not depend on what this machine ran before
_run_dir("JISPH_CACHE", "jisph-tests-cache-")


@pytest.fixture(scope="session")
def experiment():
    """``experiment(name)``: the module experiments/<name>.py, loaded from its file (the scripts are
    not a package)."""
    import importlib.util

    def load(name):
        path = os.path.join(os.path.dirname(__file__), "..", "experiments", f"{name}.py")
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load


@pytest.fixture(scope="session")
def shared_data():
    if not os.path.isdir(SHARED):
        pytest.skip("../shared/data not present")
    return SHARED


@pytest.fixture
def x64():
    """Float64 for one test (gradient checks against finite differences), the setting restored after."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", previous)


def run_interrupted(spec, out_dir, after=0.1):
    """``jisph.driver.run_spec`` stopped as by Ctrl-C at the first chunk end past ``after`` seconds of
    simulated time; returns the RunFailed it raised (the output and checkpoint are in ``out_dir``)."""
    import jisph
    from jisph import driver

    def ctrl_c(state, diag, elapsed):
        if float(state.t) > after:
            raise KeyboardInterrupt

    with pytest.raises(jisph.RunFailed) as err:
        driver.run_spec(spec, out_dir, progress=ctrl_c)
    return err.value
