import atexit
import os
import shutil
import tempfile

# The tests' programs are small: compiling dominates their time, and XLA's CPU backend compiles them
# faster with LLVM's lighter optimisation: a 20-step tank test 20.6 s at the default level, 12.4 s at 1,
# 10.7 s at 0, but level 0 runs the mesh winding numbers 5.5x slower (57 s against 10.4; level 1:
# 13.3 s). The suite on 2 cores: 1331 s at the default level, 842 s at 0, 948 s at 1. The results
# differ from optimised code by reordered sums only. Set before jax starts its
# backend; the notebooks' kernels inherit it. The goldens are recorded the same way.
XLA_TEST_FLAGS = "--xla_backend_optimization_level=1"
if XLA_TEST_FLAGS not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + XLA_TEST_FLAGS).strip()

import jax  # noqa: E402
import pytest  # noqa: E402

SHARED = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")

# Many tests build the same small solver and compile the same programs; XLA's persistent cache, in a
# directory fresh for every pytest run (so no result depends on an earlier run), compiles each once
# (test_run, test_stability, test_effects: 139 -> 123 s).
_XLA_CACHE = tempfile.mkdtemp(prefix="jisph-tests-xla-")
atexit.register(shutil.rmtree, _XLA_CACHE, ignore_errors=True)
jax.config.update("jax_compilation_cache_dir", _XLA_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
os.environ["JISPH_COMPILATION_CACHE"] = _XLA_CACHE  # what jisph.enable_compilation_cache (jisph run) takes
# packed fills (jisph.packing) likewise: a fill cached by an earlier run under other compiler settings
# differs in its last bits, and the goldens must not depend on what this machine ran before
_PACK_CACHE = tempfile.mkdtemp(prefix="jisph-tests-cache-")
atexit.register(shutil.rmtree, _PACK_CACHE, ignore_errors=True)
os.environ["JISPH_CACHE"] = _PACK_CACHE


@pytest.fixture(scope="session")
def shared_data():
    if not os.path.isdir(SHARED):
        pytest.skip("../shared/data not present")
    return SHARED
