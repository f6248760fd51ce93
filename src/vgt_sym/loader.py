"""Load a generated directory into a read-only :class:`~vgt_sym.model.Model`.

What :func:`load` trusts, in order (any fault is a :class:`GeneratedCodeError` naming the file
or manifest field and the fault; nothing is compiled, deserialized or loaded before its check):

1. ``manifest.json`` (format 2, MANIFEST_SCHEMA.md), validated field by field
   (:mod:`vgt_sym.manifest`); every path it names stays inside the directory.
2. Every file it lists, by sha256; ``params`` against the hashed geometry copy.
3. Staleness: the geometry source (by the hash of its parsed content) and the derivation
   sources, found relative to the directory; a source that cannot be found is reported by one
   ``RuntimeWarning`` naming it (except in an installed copy, checked when it was built).
4. Each serialized function (deserialized from the checked bytes): its name and signature
   against the manifest, and ``vgt_params()`` against ``params``.
5. The compiled library (:mod:`vgt_sym.compiled`: cached, checked against its sidecar before
   it is loaded): each function, map and accumulated step against the manifest's signature and
   chunk sizes, and ``vgt_params()`` against ``params``. Without a compiler or a usable cache,
   the serialized functions are used, with one warning.
6. The threaded batch driver (:func:`vgt_sym.parallel.build_driver`, compiled into the same
   cache): without it batches stay on one thread, with one warning.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from types import MappingProxyType

import casadi as ca

from . import compiled, parallel
from . import manifest as mf
from .errors import GeneratedCodeError, InvalidInputError
from .model import Model
from .parametric import with_params
from .validate import check_choice

BACKENDS = ("compiled", "serialized")
INSTALLED_DIR = "_generated"  # the copy of generated/ inside an installed vgt_sym
PARAMS_FUNCTION = "vgt_params"
REQUIRED = (*Model.FUNCTIONS, PARAMS_FUNCTION)


def default_generated_dir() -> Path:
    """``$VGT_SYM_GENERATED`` if set; else the checkout's ``generated/`` when vgt_sym runs from
    a source checkout (``src/vgt_sym``); else the copy installed with the package."""
    env = os.environ.get("VGT_SYM_GENERATED")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent
    checkout = here.parent.parent
    if (here.parent.name == "src" and (checkout / "pyproject.toml").is_file()
            and (checkout / "codegen").is_dir()):
        return checkout / "generated"
    return here / INSTALLED_DIR


def _fix(gdir: Path, m: dict | None = None) -> str:
    """How to repair ``gdir``: reinstall an installed copy, else regenerate it."""
    if mf.is_installed_copy(gdir):
        return "reinstall vgt_sym (pip install --force-reinstall vgt_sym)"
    geometry = (mf.source_path(gdir, m["geometry"]["source"]) if m is not None
                else "<its geometry file>")
    return f"regenerate it: `{mf.regenerate_command(geometry, gdir)}`"


def _directory(generated_dir) -> Path:
    if generated_dir is None:
        path = default_generated_dir()
    elif isinstance(generated_dir, (str, os.PathLike)):
        path = Path(generated_dir)
    else:
        raise InvalidInputError(f"generated_dir must be a path, not {type(generated_dir).__name__}")
    if not path.is_dir():
        what = "is not a directory" if path.exists() else "not found"
        raise GeneratedCodeError(
            f"{path}: generated directory {what}; generate it with `make codegen OUT={path}` "
            "(or set VGT_SYM_GENERATED / pass load(path))"
        )
    return Path(os.path.realpath(path))


def _read(gdir: Path) -> tuple[dict, dict[str, bytes], list[str]]:
    """(validated manifest, the checked bytes of every listed file, missing sources)."""
    fix = _fix(gdir)
    mpath = mf.inside(gdir, mf.MANIFEST, fix)
    if not mpath.is_file():
        raise GeneratedCodeError(f"{gdir / mf.MANIFEST} not found: this is not a generated "
                                 f"directory; {fix}")
    m = mf.validate(mf.parse(mpath, fix), gdir / mf.MANIFEST, fix)
    fix = _fix(gdir, m)
    files = mf.read_files(gdir, m, fix)
    mf.check_params(gdir, m, _text(files[mf.GEOMETRY_COPY], gdir / mf.GEOMETRY_COPY, fix), fix)
    missing = mf.check_sources(gdir, m)
    return m, files, missing


def _text(data: bytes, path: Path, fix: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise GeneratedCodeError(f"{path}: not UTF-8 text; {fix}") from None


def read_manifest(generated_dir: str | Path) -> dict:
    """The manifest of ``generated_dir``: validated, its files checked, not stale."""
    gdir = _directory(generated_dir)
    m, _, missing = _read(gdir)
    _warn_missing(gdir, m, missing, stacklevel=2)
    return m


def _warn_missing(gdir: Path, m: dict, missing: list[str], stacklevel: int) -> None:
    if missing:
        warnings.warn(
            f"vgt_sym: cannot check whether {gdir} is stale: {' and '.join(missing)} not found "
            f"(moved?); if they changed, `{mf.regenerate_command('<geometry file>', gdir)}`",
            RuntimeWarning, stacklevel=stacklevel + 1,
        )


# --- signatures --------------------------------------------------------------------------------
def _shape(sp: ca.Sparsity) -> tuple[int, int]:
    return (int(sp.size1()), int(sp.size2()))


# The carried states of a closed-loop step's mapaccum (input -> output), as codegen/emit.py's
# CARRIED: x, and the encoder reading qm of the parametric steps. Their inputs are one column.
CARRIED = MappingProxyType({"x": "x_next", "qm": "qm_next"})


def mapaccum(f: ca.Function, name: str, chunk: int) -> ca.Function:
    """CasADi's own ``chunk``-step loop of the step ``f`` (its CARRIED states fed forward), the
    form of the generated ``<step>_acc``."""
    ins = [f.name_in(i) for i in range(f.n_in())]
    outs = [f.name_out(i) for i in range(f.n_out())]
    acc_in = [ins.index(k) for k in CARRIED if k in ins]
    if acc_in == [0]:
        return f.mapaccum(name, chunk)
    return f.mapaccum(name, chunk, acc_in, [outs.index(CARRIED[ins[i]]) for i in acc_in], {})


def _check_signature(f: ca.Function, entry: dict, what: str, fix: str, *, name: str,
                     cols: int = 1, first_input_cols: int | None = None) -> None:
    """``f`` has the manifest's signature of ``entry``; a map multiplies the columns of every
    argument by its chunk (``cols``), a mapaccum all but its carried inputs' (CARRIED: the
    first input, and the encoder reading ``qm`` of the parametric steps)."""
    if f.name() != name:
        raise GeneratedCodeError(f"{what} holds the function {f.name()!r}, not {name!r}; {fix}")
    for side, n, arg_name, sparsity in (("inputs", f.n_in(), f.name_in, f.sparsity_in),
                                        ("outputs", f.n_out(), f.name_out, f.sparsity_out)):
        args = entry[side]
        if n != len(args):
            raise GeneratedCodeError(f"{what}: {name} has {n} {side}, the manifest lists "
                                     f"{len(args)} ({[a['name'] for a in args]}); {fix}")
        for i, arg in enumerate(args):
            rows, c = arg["shape"]
            carried = i == 0 or arg["name"] in CARRIED
            k = cols if side == "outputs" or not carried or first_input_cols is None \
                else first_input_cols
            want = (rows, c * k)
            sp = sparsity(i)
            if arg_name(i) != arg["name"] or _shape(sp) != want or not sp.is_dense():
                raise GeneratedCodeError(
                    f"{what}: {side[:-1]} {i} of {name} is {arg_name(i)!r} "
                    f"{_shape(sp)}{'' if sp.is_dense() else ' sparse'}, the manifest says "
                    f"{arg['name']!r} {want} dense; {fix}"
                )


def _check_chunked(f: ca.Function, entry: dict, what: str, fix: str, name: str, field: str,
                   chunk: int, accumulated: bool, mpath: Path) -> None:
    """A map / mapaccum of ``entry``: its own sparsity must show the manifest's chunk."""
    if f.n_out() == len(entry["outputs"]) > 0:
        own = f.size2_out(0) // max(entry["outputs"][0]["shape"][1], 1)
        if own != chunk:
            raise GeneratedCodeError(
                f"{mpath}: field '{field}' = {chunk}, but {name} in {what} evaluates {own} "
                f"per call (its own sparsity); {fix}"
            )
    _check_signature(f, entry, what, fix, name=name, cols=chunk,
                     first_input_cols=1 if accumulated else None)


def _deserialize(data: bytes, path: Path, fix: str) -> ca.Function:
    try:
        obj = ca.StringDeserializer(data.decode("ascii")).unpack()
    except (UnicodeDecodeError, RuntimeError) as exc:
        raise GeneratedCodeError(f"{path}: not a serialized CasADi function ({str(exc)[:200]}); "
                                 f"{fix}") from None
    if not isinstance(obj, ca.Function):
        raise GeneratedCodeError(f"{path}: holds a {type(obj).__name__}, not a CasADi "
                                 f"function; {fix}")
    return obj


def _params_of(f: ca.Function, what: str, fix: str) -> list[float]:
    try:
        out = f.call([])[0]
    except RuntimeError as exc:
        raise GeneratedCodeError(f"{what}: {PARAMS_FUNCTION}() failed ({exc}); {fix}") from None
    return [float(v) for v in ca.DM(out).full().ravel(order="F")]


def _check_entries(gdir: Path, m: dict, fix: str) -> dict[str, dict]:
    entries = {e["name"]: e for e in m["functions"]}
    missing = [n for n in REQUIRED if n not in entries]
    if missing:
        raise GeneratedCodeError(f"{gdir / mf.MANIFEST}: field 'functions' lacks {missing}; "
                                 f"{fix}")
    p = entries[PARAMS_FUNCTION]
    n = len(mf.params_vector(m["geometry"]["params"]))
    if p["inputs"] or [(o["name"], o["shape"]) for o in p["outputs"]] != [("params", [n, 1])]:
        raise GeneratedCodeError(f"{gdir / mf.MANIFEST}: field 'functions' ({PARAMS_FUNCTION}) "
                                 f"must be ()->(params[{n}x1]); {fix}")
    return entries


# --- backends ----------------------------------------------------------------------------------
def _serialized(gdir: Path, m: dict, files: dict[str, bytes], fix: str) -> dict[str, ca.Function]:
    out = {}
    for entry in m["functions"]:
        path = gdir / entry["serialized"]
        f = _deserialize(files[entry["serialized"]], path, fix)
        _check_signature(f, entry, str(path), fix, name=entry["name"])
        out[entry["name"]] = f
    what = str(gdir / next(e["serialized"] for e in m["functions"]
                           if e["name"] == PARAMS_FUNCTION))
    mf.compare_params(gdir / mf.MANIFEST, m, _params_of(out[PARAMS_FUNCTION], what, fix), what,
                      fix)
    return out


def _with_chunked(m: dict, functions: dict[str, ca.Function]) -> dict[str, ca.Function]:
    """The serialized backend's maps and accumulated steps (CasADi's VM, same chunks as C)."""
    out = dict(functions)
    for e in m["functions"]:
        f = functions[e["name"]]
        if "map" in e:
            out[e["map"]] = f.map(e["map"], "serial", m["map_chunk"], [], [])
        if "accumulated" in e:
            out[e["accumulated"]] = mapaccum(f, e["accumulated"], m["sim_chunk"])
    return out


def _compiled(gdir: Path, m: dict, lib: Path, fix: str) -> dict[str, ca.Function]:
    """Every function, map and accumulated step from the verified library ``lib``."""
    c_path = gdir / m["c_source"]
    what = f"{lib} (compiled from {c_path})"
    out = {}
    for e in m["functions"]:
        for key, name in (("function", e["name"]), ("map", e.get("map")),
                          ("accumulated", e.get("accumulated"))):
            if name is None:
                continue
            try:
                f = ca.external(name, str(lib))
            except RuntimeError as exc:
                if "Cannot load shared library" in str(exc):
                    raise OSError(f"cannot load {lib}: {str(exc).splitlines()[-1][:200]}") \
                        from None
                raise GeneratedCodeError(f"{c_path}: has no function {name!r} listed in the "
                                         f"manifest; {fix}") from None
            if key == "function":
                _check_signature(f, e, what, fix, name=name)
            else:
                field = "map_chunk" if key == "map" else "sim_chunk"
                _check_chunked(f, e, what, fix, name, field, m[field], key == "accumulated",
                               gdir / mf.MANIFEST)
            out[name] = f
    mf.compare_params(gdir / mf.MANIFEST, m, _params_of(out[PARAMS_FUNCTION], what, fix),
                      f"{PARAMS_FUNCTION}() of {what}", fix)
    return out


def load(generated_dir: str | Path | None = None, backend: str = "compiled") -> Model:
    """Load the model of ``generated_dir`` (default: :func:`default_generated_dir`).

    On first use the C source is compiled with the system C compiler into a cached shared
    library; with no compiler or no usable cache (or ``backend="serialized"``) the serialized
    CasADi functions are used (one warning says why). Refuses a damaged directory, or one made
    from a geometry file or derivation that has changed since (:class:`GeneratedCodeError`,
    naming the file, the fault and the command that regenerates the directory).
    """
    check_choice(backend, BACKENDS, "backend")
    gdir = _directory(generated_dir)
    m, files, missing = _read(gdir)
    fix = _fix(gdir, m)
    _check_entries(gdir, m, fix)
    symbolic = _serialized(gdir, m, files, fix)
    _warn_missing(gdir, m, missing, stacklevel=2)
    functions, used = None, "serialized"
    if backend == "compiled":
        result = compiled.build(gdir / m["c_source"])
        problems = list(result.problems)
        if result.library is not None:
            try:
                functions, used = _compiled(gdir, m, result.library, fix), "compiled"
            except OSError as exc:  # e.g. a cache on a noexec mount
                problems.append(str(exc))
        if problems:
            tail = ("the serialized CasADi functions are used, which are correct but several "
                    "times slower" if functions is None else f"using {result.library.parent}")
            warnings.warn(f"vgt_sym: {'; '.join(problems)}; {tail}", RuntimeWarning,
                          stacklevel=2)
    library = driver = None  # the compiled library and the threaded batch driver (parallel)
    if functions is None:
        functions = _with_chunked(m, symbolic)
    else:
        library = result.library
        driver, why = parallel.build_driver(gdir)
        if why is not None:
            warnings.warn(f"vgt_sym: batched evaluation stays on one thread: {why}",
                          RuntimeWarning, stacklevel=2)
    return Model(gdir, m, functions, used, symbolic=symbolic, parametric=with_params,
                 library=library, driver=driver)
