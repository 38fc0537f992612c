"""C emission, one compile per model, and the on-disk cache of the compiled libraries.

:func:`library_for` turns a :class:`~.model.ModelDescription` into the path of a
shared library exporting the C functions of :mod:`formation.codegen`'s ABI:

1. the key is the SHA-256 of every number the code folds in, plus the
   generator's version, CasADi's version and the compile command
   (:meth:`ModelDescription.digest`);
2. ``<cache>/<key>.so`` is used when its bytes match the digest recorded beside
   it (``<key>.sha256``), so a truncated or overwritten library is rebuilt, not
   loaded;
3. otherwise, under an exclusive lock on ``<key>.lock`` (two processes wanting
   the same model: the second waits, then finds the first one's library), the
   functions are traced on ``casadi.SX`` (:mod:`.symbolic`), emitted as C,
   compiled with the system C compiler into a temporary file and moved into
   place with ``os.replace`` (atomic: a reader sees the old file or the new one,
   never half of one). The compile is announced once, through ``on_compile``.

The cache is ``$FORMATION_CODEGEN_CACHE`` if set, else
``$XDG_CACHE_HOME/formation/codegen``, else ``~/.cache/formation/codegen``.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

from importlib import metadata

from .errors import CodegenUnavailable
from .model import ModelDescription

# casadi (and .symbolic) are imported only to generate: a cache hit costs no casadi import (0.15-0.3 s)

try:  # POSIX; elsewhere two processes may both compile (each result is complete: os.replace)
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

__all__ = ["ABI_VERSION", "GENERATOR_VERSION", "cache_dir", "c_source", "library_for", "compile_command", "plant_step_source"]

logger = logging.getLogger("formation.codegen")

#: Version of the exported C functions (``formation_abi_version()``); bumped when a signature changes
#: (2: ``formation_integrate``; 3: the four-lane functions of :mod:`.lanes`; 4: ``formation_nq``, models
#: with a root, whose libraries have no plant step and no lanes).
ABI_VERSION = 4
#: Version of the generated code; bumped when the algorithms change, so old cache entries are not reused.
GENERATOR_VERSION = "6"
#: Seconds the symbolic tracing and C emission may take before the model falls back.
GENERATION_BUDGET = 120.0
#: Seconds the compiler may take.
COMPILE_BUDGET = 600.0
#: Optimisation and linking flags (no -ffast-math and no fused multiply-add: results must equal
#: Pinocchio's to rounding, and the lanes of .lanes the scalar code's).
CFLAGS = ("-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-fno-math-errno", "-ffp-contract=off", "-Wno-psabi")
#: With glibc's vector math library the lanes' sin/cos are one call per four angles (.lanes).
MVEC = ("-DFORMATION_MVEC", "-lmvec")
#: The plant's step every library compiles (its text is part of the cache key).
PLANT_STEP = Path(__file__).resolve().parent.parent / "kernel" / "plant_step.h"


def cache_dir() -> Path:
    """Where compiled libraries are kept (see the module docstring); not created here."""
    override = os.environ.get("FORMATION_CODEGEN_CACHE")
    if override:
        return Path(override).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "formation" / "codegen"


def compiler() -> list[str]:
    """The C compiler command: ``$CC`` if set, else ``cc`` or ``gcc`` on the PATH.

    Raises:
        CodegenUnavailable: none found.
    """
    chosen = os.environ.get("CC")
    if chosen:
        return shlex.split(chosen)
    for name in ("cc", "gcc", "clang"):
        found = shutil.which(name)
        if found:
            return [found]
    raise CodegenUnavailable("no C compiler (cc, gcc or clang on the PATH, or $CC) to compile generated dynamics")


def compile_command(source: Path, output: Path, mvec: bool = True) -> list[str]:
    """The compile of one generated file; ``mvec``: with libmvec's vector sin/cos for the lanes."""
    return [*compiler(), *CFLAGS, "-o", str(output), str(source), *(MVEC if mvec else ()), "-lm"]


def _key(model: ModelDescription) -> str:
    return model.digest(_salt())


@functools.cache  # (an installed package's versions and files do not change under a running process)
def _salt() -> str:
    """What a library depends on besides its model: the generator, the ABI, CasADi, the flags, the plant's step."""
    flags = " ".join(CFLAGS)
    step = hashlib.sha256(plant_step_source().encode()).hexdigest()
    return f"formation.codegen {GENERATOR_VERSION} abi {ABI_VERSION} casadi {_casadi_version()} {flags} step {step}"


def _casadi_version() -> str:
    try:
        return metadata.version("casadi")
    except metadata.PackageNotFoundError:  # pragma: no cover - casadi is a dependency
        raise CodegenUnavailable("casadi is not installed (pip install casadi): dynamics cannot be generated") from None


# -- C emission -----------------------------------------------------------------------------------------------

_PREFIX = "formation_impl_"


def _call(function, inputs: list[str], outputs: list[str]) -> str:
    """The body that calls CasADi's generated ``function`` with stack work arrays (re-entrant: no static state)."""
    n_arg, n_res = max(function.sz_arg(), 1), max(function.sz_res(), 1)
    n_iw, n_w = max(function.sz_iw(), 1), max(function.sz_w(), 1)
    args = ", ".join(inputs + ["0"] * (n_arg - len(inputs)))
    results = ", ".join(outputs + ["0"] * (n_res - len(outputs)))
    return (
        f"  const double *arg_[{n_arg}] = {{{args}}};\n"
        f"  double *res_[{n_res}] = {{{results}}};\n"
        f"  casadi_int iw_[{n_iw}];\n"
        f"  double w_[{n_w}];\n"
        f"  {function.name()}(arg_, res_, iw_, w_, 0);\n"
    )


def c_source(model: ModelDescription, key: str, budget: float = GENERATION_BUDGET) -> str:
    """The whole C file: CasADi's generated functions and the exported ABI wrappers.

    Raises:
        CodegenUnavailable: tracing and emission took longer than ``budget`` seconds.
    """
    import casadi as ca

    from .lanes import lane_source
    from .symbolic import build_functions

    start = time.monotonic()
    by_name = build_functions(model, _PREFIX)
    generator = ca.CodeGenerator("formation_generated.c", {"with_header": False, "with_export": False, "casadi_real": "double"})
    for function in by_name.values():
        generator.add(function)
        if time.monotonic() - start > budget:
            raise CodegenUnavailable(
                f"robot {model.name!r}: generating its dynamics took over {budget:.0f} s; "
                "Pinocchio's generic algorithms are used"
            )
    # CasADi's own C functions are named after the Functions (formation_impl_*), hidden (-fvisibility=hidden)
    body = generator.dump()
    nv, nq, nframes = model.nv, model.nq, len(model.frames)
    out = [
        f"/* Generated by formation.codegen {GENERATOR_VERSION} (CasADi {ca.__version__}) for robot {model.name!r}.",
        f"   Model key {key}. Do not edit: the cache rebuilds it from the model. */",
        body,
        '#define FORMATION_EXPORT __attribute__((visibility("default")))',
        f"FORMATION_EXPORT int formation_abi_version(void) {{ return {ABI_VERSION}; }}",
        f'FORMATION_EXPORT const char *formation_model_key(void) {{ return "{key}"; }}',
        f"FORMATION_EXPORT int formation_nv(void) {{ return {nv}; }}",
        f"FORMATION_EXPORT int formation_nq(void) {{ return {nq}; }}",
        f"FORMATION_EXPORT int formation_nframes(void) {{ return {nframes}; }}",
        "FORMATION_EXPORT void formation_rnea(const double *q, const double *v, const double *a, double *tau) {",
        _call(by_name["rnea"], ["q", "v", "a"], ["tau"]) + "}",
        # static, so that formation_integrate may inline it (an exported symbol could be interposed)
        "static void formation_aba_(const double *q, const double *v, const double *tau, double *qdd) {",
        _call(by_name["aba"], ["q", "v", "tau"], ["qdd"]) + "}",
        "FORMATION_EXPORT void formation_aba(const double *q, const double *v, const double *tau, double *qdd) {",
        "  formation_aba_(q, v, tau, qdd);\n}",
        "FORMATION_EXPORT void formation_rnea_polarised(const double *q, const double *v, const double *w,"
        " const double *a, double *out) {",
        _call(by_name["rnea_polarised"], ["q", "v", "w", "a"], ["out"]) + "}",
    ]
    if model.root is None:
        out.append(_integrator(nv))
        out.append(lane_source(by_name["aba"], by_name["rnea_polarised"], plant_step_source()))
    else:  # a root's q is on its group: the loop steps it (plant_step_on_group), calling the ABA above
        out.append("FORMATION_EXPORT int formation_lanes(void) { return 0; }")
    for kind, outputs, signature in (
        ("frame", ["p", "J", "Jdot"], "double *p, double *J, double *Jdot"),
        ("pose", ["R", "p", "J", "Jdot"], "double *R, double *p, double *J, double *Jdot"),
    ):
        symbol = "formation_frame" if kind == "frame" else "formation_frame_pose"
        cases = "".join(
            f"  case {k}: {{\n{_call(by_name[f'{kind}_{k}'], ['q', 'v'], outputs)}  return 0; }}\n" for k in range(nframes)
        )
        out.append(
            f"FORMATION_EXPORT int {symbol}(int k, const double *q, const double *v, {signature}) {{\n"
            f"  switch (k) {{\n{cases}  default: return -1;\n  }}\n}}"
        )
    return "\n".join(out) + "\n"


def plant_step_source() -> str:
    """The plant's step, ``formation/kernel/plant_step.h``: the compiled loop's own, pasted into every library.

    Raises:
        CodegenUnavailable: the file cannot be read (a broken install).
    """
    try:
        return PLANT_STEP.read_text()
    except OSError as error:
        raise CodegenUnavailable(f"cannot read the plant's step {PLANT_STEP}: {error}") from None


def _integrator(nv: int) -> str:
    """``formation_integrate``: one control period of the plant with the torque held, in C.

    The compiled loop's RK4 and semi-implicit Euler (``plant_step.h``, which its Pinocchio path
    includes too), compiled here with the generated ABA, so that the compiler sees the ABA, the
    fixed joint count and the stage arithmetic in one translation unit (no call per stage, loops
    of ``nv`` unrolled).
    """
    return f"""
#define FORMATION_NV {nv}
/* τ at a stage: u − (F_v q̇ + F_c sign(q̇)) with friction (fv, fc not NULL), else u itself. */
static inline const double *formation_stage_torque_(const double *u, const double *fv, const double *fc,
                                                     const double *v, double *tau) {{
  if (fv == 0) return u;
  for (int c = 0; c < FORMATION_NV; ++c)
    tau[c] = u[c] - (fv[c] * v[c] + fc[c] * (double)((v[c] > 0.0) - (v[c] < 0.0)));
  return tau;
}}
#define PLANT_STEP_NAME formation_plant_step_
#define PLANT_STEP_T double
#define PLANT_STEP_NQ FORMATION_NV
#define PLANT_STEP_NV FORMATION_NV
#define PLANT_STEP_PARAMETERS
#define PLANT_STEP_ABA(q, v, tau, qdd) formation_aba_(q, v, tau, qdd)
#define PLANT_STEP_TORQUE(u, fv, fc, v, tau) formation_stage_torque_(u, fv, fc, v, tau)
{plant_step_source()}
FORMATION_EXPORT void formation_integrate(int rk4, int substeps, double h, const double *u, const double *fv,
                                          const double *fc, double *q, double *v) {{
  formation_plant_step_(rk4, substeps, h, u, fv, fc, q, v);
}}"""


# -- the cache ------------------------------------------------------------------------------------------------


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _valid(library: Path, record: Path) -> bool:
    """The library exists and its bytes are the ones recorded when it was compiled."""
    try:
        return record.read_text().strip() == _file_digest(library)
    except OSError:
        return False


@contextmanager
def _locked(path: Path):
    with open(path, "a+") as handle:
        if fcntl is not None:
            fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            if fcntl is not None:
                fcntl.flock(handle, fcntl.LOCK_UN)


def _write_atomic(path: Path, data: bytes) -> None:
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(data)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def library_for(
    model: ModelDescription,
    *,
    directory: Path | None = None,
    on_compile: Callable[[str], None] | None = None,
    budget: float = GENERATION_BUDGET,
) -> Path:
    """The compiled library of ``model``: from the cache, or generated and compiled now (once).

    Args:
        model: from :func:`.model.describe`.
        directory: the cache (default :func:`cache_dir`).
        on_compile: called with ``"compiling generated dynamics for <robot> (once)"``
            before a compile (default: logged at INFO on ``formation.codegen``).
        budget: seconds the tracing and emission may take.

    Raises:
        CodegenUnavailable: over the budget, no compiler, the compiler failed, or
            the cache directory cannot be written.
    """
    key = _key(model)
    directory = Path(directory) if directory is not None else cache_dir()
    library, record = directory / f"{key}.so", directory / f"{key}.sha256"
    if _valid(library, record):
        return library
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise CodegenUnavailable(f"cannot create the generated-dynamics cache {directory}: {error}") from None
    with _locked(directory / f"{key}.lock"):
        if _valid(library, record):  # another process compiled it while this one waited
            return library
        message = f"compiling generated dynamics for {model.name} (once)"
        (on_compile or logger.info)(message)
        source = c_source(model, key, budget)
        with tempfile.TemporaryDirectory(dir=directory, prefix=f"{key}.build.") as build:
            c_file, so_file = Path(build) / f"{key}.c", Path(build) / f"{key}.so"
            c_file.write_text(source)
            try:
                for mvec in (True, False):  # without libmvec (not glibc): the lanes call libm lane by lane
                    command = compile_command(c_file, so_file, mvec)
                    result = subprocess.run(command, capture_output=True, text=True, timeout=COMPILE_BUDGET)
                    if result.returncode == 0:
                        break
            except subprocess.TimeoutExpired:
                raise CodegenUnavailable(
                    f"robot {model.name!r}: compiling its generated dynamics took over {COMPILE_BUDGET:.0f} s"
                ) from None
            except OSError as error:
                raise CodegenUnavailable(f"cannot run the C compiler {command[0]}: {error}") from None
            if result.returncode != 0:
                raise CodegenUnavailable(
                    f"robot {model.name!r}: the C compiler failed on its generated dynamics "
                    f"({shlex.join(command)}):\n{result.stderr.strip()[-2000:]}"
                )
            digest = _file_digest(so_file)
            os.replace(so_file, library)  # same file system: atomic
            os.replace(c_file, directory / f"{key}.c")  # kept for reading (the lead's kernel, a bug report)
        _write_atomic(record, digest.encode())
    return library
