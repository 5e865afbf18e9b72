"""Lazy JIT: a module's numba kernels stay plain Python functions until first use, then every one is compiled with
`cache=True, nogil=True` at once (so importing a module costs only numpy, and the kernels release the GIL for the
preview's worker thread).

Kernels are rebound by name in the module's namespace, so that a kernel calling another resolves to the compiled
one and numba can cache both on disk. Usage in a module:

    _kernel = LazyKernels(globals(), fastmath=...)   # options are numba.njit's

    @_kernel
    def _step(...): ...

    def public(...):
        _kernel.compile()
        return _step(...)
"""

import threading


class LazyKernels:
    """The registry of one module's kernels: a decorator that records a function, and compile() to rebind them all
    to numba dispatchers (once; thread-safe)."""

    def __init__(self, namespace, **options):
        self._namespace = namespace
        self._names = []
        self._options = {"cache": True, "nogil": True, **options}
        self._lock = threading.Lock()
        self.compiled = False

    def __call__(self, fn):
        self._names.append(fn.__name__)
        return fn

    def compile(self):
        if self.compiled:
            return
        with self._lock:
            if not self.compiled:
                import numba
                ns = self._namespace
                for name in self._names:
                    ns[name] = numba.njit(**self._options)(ns[name])
                self.compiled = True
