"""A Dask worker preload (``dask worker --preload tests/plugins/other_build.py``) that makes the worker report another
commit, as a worker installed from another checkout would: the engine must refuse it."""

import dataclasses

from anymal_lqr.experiments import engine

OTHER_COMMIT = "0123456789abcdef0123456789abcdef01234567"
_real = engine.current_build()
engine.current_build = lambda: dataclasses.replace(_real, commit=OTHER_COMMIT)  # type: ignore[method-assign]
