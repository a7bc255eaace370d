import atexit
import os
import shutil
import tempfile

import jax
import pytest

SHARED = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")

# Many tests build the same small solver and compile the same programs; XLA's persistent cache, in a
# directory fresh for every pytest run (so no result depends on an earlier run), compiles each once
# (test_run, test_stability, test_effects: 139 -> 123 s).
_XLA_CACHE = tempfile.mkdtemp(prefix="jisph-tests-xla-")
atexit.register(shutil.rmtree, _XLA_CACHE, ignore_errors=True)
jax.config.update("jax_compilation_cache_dir", _XLA_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
os.environ["JISPH_COMPILATION_CACHE"] = _XLA_CACHE  # what jisph.enable_compilation_cache (jisph run) takes


@pytest.fixture(scope="session")
def shared_data():
    if not os.path.isdir(SHARED):
        pytest.skip("../shared/data not present")
    return SHARED
