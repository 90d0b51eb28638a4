"""Generated and compiled C code for CasADi functions, cached by a hash of the problem.

``compile_function(f)`` writes ``f`` as C (``casadi.CodeGenerator``), compiles it once with the
machine's C compiler into a shared library and loads it with ``casadi.external``. The
library's file name is the SHA-256 of the generated source, the compiler and its flags, so
the same problem compiles on the first run and loads on every later one, and any change of
the problem (horizon, weights, model, solver options) makes a new library. Compiling takes
15 s to 3 minutes for the NMPC's solvers at ``-O1`` on a busy 2-core machine (the condensed
real-time iteration is the longest: its condensing is straight-line code); loading takes
milliseconds.

Where no C compiler is found (or compiling fails), ``compile_function`` returns ``None`` and
says why in one warning; the caller keeps the interpreted function.

:class:`BufferedCall` evaluates a function on preallocated NumPy arrays (CasADi's
``Function.buffer``), which skips the conversion of every argument to and from ``DM``: a
fixed cost of the order of 0.1 ms per NMPC solve, a fifth of a compiled real-time iteration.

Cache folder: ``$SSMR_CACHE_DIR`` if set, else ``~/.cache/ssmr-tracking``; the compiler:
``$CC`` if set, else the first of ``gcc``, ``cc``, ``clang`` on the ``PATH``.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

#: Compiler flags: a position-independent shared library at -O1, which compiles the NMPC's
#: solver in about 15 s against 74 s at -O3 for the same solve time (0.881 against 0.886 ms
#: median per step, measured in one run on the shared 2-core machine).
DEFAULT_FLAGS = ("-O1", "-fPIC", "-shared")
#: Candidate compilers, tried in order when ``$CC`` is not set.
COMPILERS = ("gcc", "cc", "clang")
#: Compiling the NMPC takes about a minute; give up (and stay interpreted) after this, s.
COMPILE_TIMEOUT_S = 900.0


class CompilationWarning(UserWarning):
    """Compiled code was asked for but cannot be had; the interpreted solver is used."""


def find_c_compiler() -> str | None:
    """Path of the C compiler to use, or None if there is none."""
    if os.environ.get("CC"):
        return shutil.which(os.environ["CC"])
    return next((path for name in COMPILERS if (path := shutil.which(name))), None)


def cache_dir() -> Path:
    """Folder of the compiled libraries (created on demand)."""
    root = os.environ.get("SSMR_CACHE_DIR")
    return Path(root) if root else Path.home() / ".cache" / "ssmr-tracking"


def compile_function(
    function: ca.Function, flags=DEFAULT_FLAGS, link: tuple = ()
) -> ca.Function | None:
    """Compiled, loaded copy of ``function``, or None (with a warning) if it cannot be had.

    Parameters
    ----------
    function : casadi.Function
        Any function CasADi can generate C code for (an SX function, or an ``nlpsol`` with
        ``sqpmethod`` and ``qrqp``).
    flags : sequence of str
        Compiler flags.
    link : sequence of str
        What the compiler needs after the source: the flags and static libraries of the
        CasADi plugins the code calls (:func:`plugin_build`).
    """
    compiler = find_c_compiler()
    if compiler is None:
        error = "no C compiler found (set $CC or install gcc)"
    else:
        try:
            library, error = _cached_library(function, compiler, (*flags, *link))
        except OSError as err:  # e.g. a cache folder that cannot be written
            error = f"cache folder {cache_dir()}: {err.strerror or err}"
    if error:
        warnings.warn(
            f"{error}: {function.name()} runs interpreted", CompilationWarning, stacklevel=2
        )
        return None
    return ca.external(function.name(), str(library))


def _cached_library(function: ca.Function, compiler: str, flags: tuple) -> tuple:
    """``(library path, None)``, compiling it unless cached, or ``(None, error)``."""
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        source = Path(tmp) / f"{function.name()}.c"
        generator = ca.CodeGenerator(source.name, {"with_header": False})
        generator.add(function)
        generator.generate(f"{tmp}/")
        key = _problem_hash(source.read_bytes(), compiler, flags)
        library = folder / f"{function.name()}_{key[:20]}.so"
        with _locked(folder / f"{library.name}.lock"):
            if not library.exists():
                error = _compile(compiler, flags, source, library)
                if error:
                    return None, f"compiling failed ({error})"
    return library, None


def _problem_hash(source: bytes, compiler: str, flags) -> str:
    digest = hashlib.sha256(source)
    digest.update("\0".join([compiler, *flags, ca.__version__]).encode())
    return digest.hexdigest()


def _compile(compiler: str, flags, source: Path, library: Path) -> str | None:
    """Compile ``source`` into ``library`` (atomically renamed); returns an error or None."""
    partial = source.with_suffix(".so")
    command = [compiler, str(source), *flags, "-o", str(partial), "-lm"]
    try:
        result = subprocess.run(
            command, capture_output=True, text=True, timeout=COMPILE_TIMEOUT_S, check=False
        )
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"{type(err).__name__}: {err}"
    if result.returncode != 0:
        last = (result.stderr.strip().splitlines() or ["no message"])[-1]
        return f"{Path(compiler).name} exit status {result.returncode}: {last}"
    os.replace(partial, library)
    return None


def plugin_build(plugin: str) -> tuple[str, ...]:
    """Compiler arguments for generated code that calls a CasADi QP plugin's library.

    ``daqp`` and ``osqp`` generate calls into their libraries, which CasADi's wheel ships
    as headers under ``casadi/include`` and as static archives beside its own libraries;
    linking the archive makes the compiled solver self-contained. Other plugins: none.
    """
    root = Path(ca.__file__).parent
    archives = {"daqp": "libdaqpstat.a", "osqp": "libosqpstatic.a"}
    if plugin not in archives:
        return ()
    return (f"-I{root / 'include'}", str(root / archives[plugin]))


class BufferedCall:
    """Call ``function`` on preallocated arrays; inputs and outputs by name.

    ``call(inputs)`` copies each given input (missing ones keep their last value), evaluates,
    and returns a dict of the output arrays, or None if the evaluation reported failure.
    The arrays are reused by the next call: copy what you keep.
    """

    def __init__(self, function: ca.Function) -> None:
        self.function = function
        self._inputs = {
            function.name_in(i): np.zeros(function.nnz_in(i)) for i in range(function.n_in())
        }
        self._outputs = {
            function.name_out(i): np.zeros(function.nnz_out(i)) for i in range(function.n_out())
        }
        self._buffer, self._evaluate = function.buffer()
        for i, array in enumerate(self._inputs.values()):
            self._buffer.set_arg(i, memoryview(array))
        for i, array in enumerate(self._outputs.values()):
            self._buffer.set_res(i, memoryview(array))

    @property
    def arguments(self) -> dict[str, np.ndarray]:
        """The input arrays by name: writing into them sets the next call's inputs."""
        return self._inputs

    def call(self, inputs: dict) -> dict[str, np.ndarray] | None:
        for name, value in inputs.items():
            np.copyto(self._inputs[name], np.ravel(value))
        self._evaluate()
        return self._outputs if self._buffer.ret() == 0 else None

    def stats(self) -> dict:
        """The function's statistics of the last call (e.g. an ``nlpsol``'s ``success``)."""
        return self._buffer.stats()


class _locked:
    """Exclusive lock on a file, so parallel workers compile a problem only once."""

    def __init__(self, path: Path) -> None:
        self._path = path

    def __enter__(self):
        self._file = open(self._path, "w")  # noqa: SIM115 (closed in __exit__)
        fcntl.flock(self._file, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc) -> None:
        fcntl.flock(self._file, fcntl.LOCK_UN)
        self._file.close()
