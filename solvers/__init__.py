"""Model-agnostic numerical machinery: time parametrisation, collocation, root finding, NLP/QP,
identification. Nothing here knows about robots.

The linear algebra here is many small dense and sparse operations; a multi-threaded BLAS makes
them several times slower on a loaded machine (seen here: 4x), so BLAS is limited to one thread
unless the user set the thread count explicitly.
"""

import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
try:  # numpy may already be loaded, in which case only a runtime limit helps
    from threadpoolctl import threadpool_limits as _limits

    if not any(_var in _os.environ and _os.environ[_var] != "1"
               for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")):
        _limits(1, user_api="blas")
except ImportError:  # pragma: no cover
    pass
