"""The manifest of a generated directory (format 2): parse, validate, check files and sources.

A generated directory is untrusted input: ``manifest.json`` is parsed without evaluating
anything, validated field by field (type, range, names; each refusal names the field), every
path it names must stay inside the directory (symlinks resolved), and every listed file must
have the listed sha256. Staleness is decided against the sources the manifest names, relative
to the directory: the geometry file by the hash of its parsed content (a comment-only edit is
not a change) and the derivation sources by the hash codegen computes.

Standard library only, so that ``setup.py`` runs the same checks when it packages
``generated/`` (no CasADi or NumPy in a build environment). The CasADi side (functions,
signatures, the parameters baked into the compiled code) is in :mod:`vgt_sym.loader`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shlex
import tomllib
from collections.abc import Iterable
from pathlib import Path

from .errors import GeneratedCodeError

FORMAT = 2
MODEL = "vgt"
MANIFEST = "manifest.json"
GEOMETRY_COPY = "geometry.toml"
# Written by the wheel build beside an installed copy: its sources were checked at build time
# (they are not installed), so their absence is expected there and not warned about.
INSTALLED_MARKER = ".vgt_sym_installed"
MAX_MANIFEST_BYTES = 16 << 20
MAX_FILE_BYTES = 256 << 20  # a larger "generated" file is refused before it is read
MAX_CHUNK = 1 << 20
BODY_IDS = ("2", "3", "4", "5", "6", "7", "8")
BODY_KEYS = ("m", "I", "rho_c")
_HEX64 = re.compile(r"[0-9a-f]{64}")
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


# --- hashes (the schema's definitions) -----------------------------------------------------------
def canonical_geometry_sha256(text: str) -> str:
    """sha256 of a geometry file's parsed content: comments and layout do not count."""
    canonical = json.dumps(tomllib.loads(text), sort_keys=True, separators=(",", ":"),
                           allow_nan=False)
    return hashlib.sha256(canonical.encode()).hexdigest()


def codegen_sha256(codegen_dir: Path, names: Iterable[str]) -> str:
    """Hash of the derivation sources, as codegen computes it: name bytes, then content."""
    h = hashlib.sha256()
    for name in names:
        h.update(name.encode())
        h.update((codegen_dir / name).read_bytes())
    return h.hexdigest()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def params_vector(params: dict) -> list[float]:
    """The parameters in ``vgt_params``' order: b, d, s1..s3_min, s1..s3_max, c, then m, I,
    rho_c of bodies 2..8."""
    out = [params["b"], params["d"], *params["s_min"], *params["s_max"], params["c"]]
    for bid in BODY_IDS:
        out += [params["bodies"][bid][k] for k in BODY_KEYS]
    return [float(v) for v in out]


PARAM_NAMES = ("b", "d", "s_min[0]", "s_min[1]", "s_min[2]", "s_max[0]", "s_max[1]",
               "s_max[2]", "c", *(f"bodies.{b}.{k}" for b in BODY_IDS for k in BODY_KEYS))


def regenerate_command(geometry: str | Path, out: Path) -> str:
    """The command that regenerates ``out`` from ``geometry`` (run in the vgt_sym checkout)."""
    return f"make codegen GEOMETRY={shlex.quote(str(geometry))} OUT={shlex.quote(str(out))}"


def is_installed_copy(gdir: Path) -> bool:
    return (gdir / INSTALLED_MARKER).is_file()


# --- parsing and field validation --------------------------------------------------------------
def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def _no_duplicates(pairs: list[tuple[str, object]]) -> dict:
    out = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key!r}")
        out[key] = value
    return out


class _Check:
    """Field-by-field checks of one manifest; every refusal names the file and the field."""

    def __init__(self, mpath: Path, fix: str):
        self.mpath = mpath
        self.fix = fix

    def fail(self, field: str, rule: str) -> GeneratedCodeError:
        return GeneratedCodeError(f"{self.mpath}: field '{field}' {rule}; {self.fix}")

    def get(self, obj: dict, key: str, where: str, kind, optional: bool = False):
        field = f"{where}.{key}" if where else key
        if key not in obj:
            if optional:
                return None
            raise self.fail(field, "is missing")
        value = obj[key]
        ok = {
            "int": isinstance(value, int) and not isinstance(value, bool),
            "number": isinstance(value, (int, float)) and not isinstance(value, bool),
            "str": isinstance(value, str),
            "dict": isinstance(value, dict),
            "list": isinstance(value, list),
        }[kind]
        if not ok:
            raise self.fail(field, f"= {_short(value)} must be a JSON {kind_name(kind)}")
        return value

    def string(self, obj, key, where, pattern: re.Pattern | None = None, optional=False):
        value = self.get(obj, key, where, "str", optional)
        if value is None:
            return None
        if pattern is not None and not pattern.fullmatch(value):
            raise self.fail(f"{where}.{key}" if where else key,
                            f"= {_short(value)} must match {pattern.pattern}")
        return value

    def number(self, obj, key, where, minimum: float, strict: bool) -> float:
        value = self.get(obj, key, where, "number")
        field = f"{where}.{key}"
        if not math.isfinite(value) or value < minimum or (strict and value == minimum):
            rule = f"{'>' if strict else '>='} {minimum}"
            raise self.fail(field, f"= {_short(value)} must be a finite number {rule}")
        return float(value)

    def chunk(self, obj, key) -> int:
        value = self.get(obj, key, "", "int")
        if not 1 <= value <= MAX_CHUNK:
            raise self.fail(key, f"= {value} must be an int in [1, {MAX_CHUNK}]")
        return value

    def relpath(self, value: str, field: str) -> str:
        if not is_safe_relpath(value):
            raise self.fail(field, f"= {_short(value)} must be a relative posix path inside the "
                                   "generated directory (no '..', no leading '/', no '\\', no "
                                   "empty or '.' parts)")
        return value


def kind_name(kind: str) -> str:
    return {"int": "integer", "number": "number", "str": "string", "dict": "object",
            "list": "array"}[kind]


def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def is_safe_relpath(value: str) -> bool:
    """A relative posix path with no '..', '.', empty parts, backslash, NUL or drive."""
    if not value or "\\" in value or "\x00" in value or value.startswith("/"):
        return False
    parts = value.split("/")
    if any(p in ("", ".", "..") for p in parts):
        return False
    return not re.match(r"[A-Za-z]:", value)


def parse(mpath: Path, fix: str) -> dict:
    """manifest.json as a dict (JSON only: no NaN, no duplicate keys, bounded size)."""
    try:
        size = mpath.stat().st_size
        if size > MAX_MANIFEST_BYTES:
            raise GeneratedCodeError(f"{mpath}: {size} bytes is not a manifest (at most "
                                     f"{MAX_MANIFEST_BYTES}); {fix}")
        raw = mpath.read_bytes()
    except OSError as exc:
        raise GeneratedCodeError(f"{mpath}: cannot be read ({exc.strerror or exc}); {fix}") \
            from None
    try:
        data = json.loads(raw.decode("utf-8"), parse_constant=_refuse_constant,
                          object_pairs_hook=_no_duplicates)
    except UnicodeDecodeError as exc:
        raise GeneratedCodeError(f"{mpath}: not UTF-8 text ({exc.reason} at byte "
                                 f"{exc.start}); {fix}") from None
    except json.JSONDecodeError as exc:
        raise GeneratedCodeError(f"{mpath}: not valid JSON ({exc.msg} at line {exc.lineno} "
                                 f"column {exc.colno}: truncated or edited?); {fix}") from None
    except (ValueError, RecursionError) as exc:
        raise GeneratedCodeError(f"{mpath}: not valid JSON ({exc}); {fix}") from None
    if not isinstance(data, dict):
        raise GeneratedCodeError(f"{mpath}: the top level must be a JSON object, not "
                                 f"{type(data).__name__}; {fix}")
    return data


def validate(m: dict, mpath: Path, fix: str) -> dict:
    """Check every field the runtime reads (MANIFEST_SCHEMA.md); returns ``m``.

    Fields the runtime does not read (notes, operation counts' explanation) may be present."""
    ck = _Check(mpath, fix)
    fmt = ck.get(m, "format", "", "int")
    if fmt != FORMAT:
        raise ck.fail("format", f"= {fmt} is not {FORMAT} (made by another vgt_sym version)")
    if ck.string(m, "model", "") != MODEL:
        raise ck.fail("model", f"= {_short(m['model'])} is not {MODEL!r}")

    files = ck.get(m, "files", "", "dict")
    if not files:
        raise ck.fail("files", "is empty")
    for rel, digest in files.items():
        ck.relpath(rel, f"files.{rel}")
        if rel == MANIFEST:
            raise ck.fail(f"files.{rel}", "must not list the manifest itself")
        if not isinstance(digest, str) or not _HEX64.fullmatch(digest):
            raise ck.fail(f"files.{rel}", f"= {_short(digest)} must be a sha256 (64 lowercase "
                                          "hex digits)")

    def listed(value: str, field: str) -> str:
        ck.relpath(value, field)
        if value not in files:
            raise ck.fail(field, f"= {_short(value)} is not listed in 'files'")
        return value

    if GEOMETRY_COPY not in files:
        raise ck.fail("files", f"does not list {GEOMETRY_COPY!r} (the copy of the geometry)")
    listed(ck.string(m, "c_source", ""), "c_source")
    listed(ck.string(m, "c_header", ""), "c_header")
    ck.chunk(m, "map_chunk")
    ck.chunk(m, "sim_chunk")
    tools = ck.get(m, "tools", "", "dict")
    for key in tools:
        ck.string(tools, key, "tools")

    geo = ck.get(m, "geometry", "", "dict")
    if not ck.string(geo, "source", "geometry") or "\x00" in geo["source"]:
        raise ck.fail("geometry.source", "must be a non-empty path")
    ck.string(geo, "sha256", "geometry", _HEX64)
    _validate_params(ck, ck.get(geo, "params", "geometry", "dict"))

    cg = ck.get(m, "codegen", "", "dict")
    if not ck.string(cg, "source", "codegen") or "\x00" in cg["source"]:
        raise ck.fail("codegen.source", "must be a non-empty path")
    ck.string(cg, "sha256", "codegen", _HEX64)
    names = ck.get(cg, "files", "codegen", "list")
    if not names:
        raise ck.fail("codegen.files", "is empty")
    for i, name in enumerate(names):
        if not isinstance(name, str):
            raise ck.fail(f"codegen.files[{i}]", f"= {_short(name)} must be a JSON string")
        ck.relpath(name, f"codegen.files[{i}]")

    functions = ck.get(m, "functions", "", "list")
    seen: set[str] = set()
    for i, entry in enumerate(functions):
        where = f"functions[{i}]"
        if not isinstance(entry, dict):
            raise ck.fail(where, f"= {_short(entry)} must be a JSON object")
        name = ck.string(entry, "name", where, _IDENT)
        where = f"functions[{i}] ({name})"
        if name in seen:
            raise ck.fail(f"{where}.name", "is listed twice")
        seen.add(name)
        ck.string(entry, "doc", where, optional=True)
        for side in ("inputs", "outputs"):
            args = ck.get(entry, side, where, "list")
            arg_names = set()
            for j, arg in enumerate(args):
                w = f"{where}.{side}[{j}]"
                if not isinstance(arg, dict):
                    raise ck.fail(w, f"= {_short(arg)} must be a JSON object")
                arg_names.add(ck.string(arg, "name", w, _IDENT))
                shape = ck.get(arg, "shape", w, "list")
                if (len(shape) != 2 or any(isinstance(s, bool) or not isinstance(s, int)
                                           or not 0 <= s <= MAX_CHUNK for s in shape)):
                    raise ck.fail(f"{w}.shape", f"= {_short(shape)} must be [rows, cols] "
                                                "(two non-negative ints)")
                ck.string(arg, "doc", w, optional=True)
            if len(arg_names) != len(args):
                raise ck.fail(f"{where}.{side}", "has two arguments of the same name")
        listed(ck.string(entry, "serialized", where), f"{where}.serialized")
        for key in ("map", "accumulated"):
            extra = ck.string(entry, key, where, _IDENT, optional=True)
            if extra is not None:
                if extra in seen:
                    raise ck.fail(f"{where}.{key}", f"= {extra!r} is used twice")
                seen.add(extra)
        for key in ("ops_cse", "ops_tree"):
            count = ck.get(entry, key, where, "int", optional=True)
            if count is not None and count < 0:
                raise ck.fail(f"{where}.{key}", f"= {count} must be >= 0")
    return m


def _validate_params(ck: _Check, p: dict) -> None:
    w = "geometry.params"
    ck.number(p, "b", w, 0.0, strict=True)
    ck.number(p, "d", w, 0.0, strict=True)
    ck.number(p, "c", w, 0.0, strict=False)
    for key in ("s_min", "s_max"):
        v = ck.get(p, key, w, "list")
        if len(v) != 3 or any(isinstance(x, bool) or not isinstance(x, (int, float))
                              or not math.isfinite(x) or x <= 0 for x in v):
            raise ck.fail(f"{w}.{key}", f"= {_short(v)} must be 3 finite numbers > 0 [m]")
    for i, (lo, hi) in enumerate(zip(p["s_min"], p["s_max"])):
        if not lo < hi:
            raise ck.fail(f"{w}.s_min[{i}]", f"= {lo} must be smaller than s_max[{i}] = {hi}")
    bodies = ck.get(p, "bodies", w, "dict")
    if sorted(bodies) != sorted(BODY_IDS):
        raise ck.fail(f"{w}.bodies", f"has bodies {sorted(bodies)}; the VGT has "
                                     f"{list(BODY_IDS)}")
    for bid in BODY_IDS:
        body = ck.get(bodies, bid, f"{w}.bodies", "dict")
        if sorted(body) != sorted(BODY_KEYS):
            raise ck.fail(f"{w}.bodies.{bid}", f"has keys {sorted(body)}, not "
                                               f"{sorted(BODY_KEYS)}")
        ck.number(body, "m", f"{w}.bodies.{bid}", 0.0, strict=True)
        ck.number(body, "I", f"{w}.bodies.{bid}", 0.0, strict=False)
        ck.number(body, "rho_c", f"{w}.bodies.{bid}", 0.0, strict=False)


# --- files inside the directory ----------------------------------------------------------------
def inside(gdir: Path, rel: str, fix: str) -> Path:
    """``gdir / rel`` with symlinks resolved, refused unless it stays inside ``gdir``."""
    path = gdir / rel
    real = Path(os.path.realpath(path))
    if not real.is_relative_to(gdir):
        raise GeneratedCodeError(f"{path}: resolves to {real}, outside {gdir}; refused "
                                 f"(a generated directory names only its own files); {fix}")
    return real


def read_file(gdir: Path, m: dict, rel: str, fix: str) -> bytes:
    """The bytes of the listed file ``rel``, checked against its sha256 in the manifest."""
    path = inside(gdir, rel, fix)
    try:
        if not path.is_file():
            what = "is missing" if not path.exists() else "is not a regular file"
            raise GeneratedCodeError(f"{gdir / rel}: {what} (listed in {MANIFEST}); {fix}")
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise GeneratedCodeError(f"{gdir / rel}: {size} bytes, more than any generated "
                                     f"file ({MAX_FILE_BYTES}); {fix}")
        data = path.read_bytes()
    except OSError as exc:
        raise GeneratedCodeError(f"{gdir / rel}: cannot be read ({exc.strerror or exc}); "
                                 f"{fix}") from None
    digest = sha256_bytes(data)
    if digest != m["files"][rel]:
        raise GeneratedCodeError(
            f"{gdir / rel}: sha256 {digest[:12]}... does not match manifest.json "
            f"({m['files'][rel][:12]}...): damaged or edited by hand; {fix}"
        )
    return data


def read_files(gdir: Path, m: dict, fix: str) -> dict[str, bytes]:
    """Every file the manifest lists, each checked (a damaged directory is refused whole)."""
    return {rel: read_file(gdir, m, rel, fix) for rel in sorted(m["files"])}


def geometry_params(text: str) -> dict:
    """The parameters of a geometry file in the manifest's form (keys as codegen/geometry.toml;
    ints read as floats). Raises KeyError/TypeError/ValueError on another layout."""
    data = tomllib.loads(text)
    g, f, bodies = data["geometry"], data["friction"], data["bodies"]

    def num(table: dict, key: str) -> float:
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TypeError(key)
        return float(v)

    return {
        "b": num(g, "b"),
        "d": num(g, "d"),
        "s_min": [num(g, f"s{i}_min") for i in (1, 2, 3)],
        "s_max": [num(g, f"s{i}_max") for i in (1, 2, 3)],
        "c": num(f, "c"),
        "bodies": {bid: {k: num(bodies[bid], k) for k in BODY_KEYS} for bid in BODY_IDS},
    }


def check_params(gdir: Path, m: dict, copy_text: str, fix: str) -> None:
    """The manifest's params and hash must be those of its (hashed) geometry copy."""
    where = gdir / GEOMETRY_COPY
    try:
        digest = canonical_geometry_sha256(copy_text)
        from_copy = params_vector(geometry_params(copy_text))
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as exc:
        raise GeneratedCodeError(f"{where}: not a readable geometry file ({exc!r}); {fix}") \
            from None
    if digest != m["geometry"]["sha256"]:
        raise GeneratedCodeError(
            f"{gdir / MANIFEST}: field 'geometry.sha256' = {m['geometry']['sha256'][:12]}... is "
            f"not the hash of {where} ({digest[:12]}...); {fix}"
        )
    compare_params(gdir / MANIFEST, m, from_copy, f"{where}", fix)


def compare_params(mpath: Path, m: dict, values: list[float], what: str, fix: str) -> None:
    """Every manifest param equals ``values`` (bit for bit: the same decimal numbers)."""
    mine = params_vector(m["geometry"]["params"])
    if len(values) != len(mine):
        raise GeneratedCodeError(f"{what} holds {len(values)} parameters, not {len(mine)}; "
                                 f"{fix}")
    for name, a, b in zip(PARAM_NAMES, mine, values):
        if a != b:
            raise GeneratedCodeError(
                f"{mpath}: field 'geometry.params.{name}' = {a!r}, but {what} has {b!r} "
                f"(edited by hand?); {fix}"
            )


# --- staleness of the sources -------------------------------------------------------------------
def source_path(gdir: Path, source: str) -> Path:
    """A source named in the manifest: relative to the generated directory, or absolute."""
    p = Path(source)
    return p if p.is_absolute() else Path(os.path.normpath(gdir / p))


def check_sources(gdir: Path, m: dict) -> list[str]:
    """Refuse a directory whose geometry or derivation sources changed since it was made.

    Returns the sources that cannot be found (the caller warns), none for an installed copy
    (checked when the wheel was built)."""
    if is_installed_copy(gdir):
        return []
    geo_path = source_path(gdir, m["geometry"]["source"])
    cmd = regenerate_command(geo_path, gdir)
    missing = []
    if geo_path.is_file():
        try:
            digest = canonical_geometry_sha256(geo_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, ValueError) as exc:
            raise GeneratedCodeError(
                f"{gdir} may be stale: its geometry source {geo_path} cannot be read as TOML "
                f"({exc}); fix the file, then run `{cmd}`"
            ) from None
        if digest != m["geometry"]["sha256"]:
            raise GeneratedCodeError(
                f"{gdir} is stale: it was made from {geo_path} with content sha256 "
                f"{m['geometry']['sha256'][:12]}..., but that file's values have changed "
                f"(sha256 {digest[:12]}...). Run `{cmd}`"
            )
    else:
        missing.append(f"geometry source {geo_path}")

    cg = m["codegen"]
    cg_dir = source_path(gdir, cg["source"])
    if cg_dir.is_dir() and all((cg_dir / n).is_file() for n in cg["files"]):
        try:
            digest = codegen_sha256(cg_dir, cg["files"])
        except OSError as exc:
            raise GeneratedCodeError(f"{cg_dir}: cannot be read ({exc}); run `{cmd}`") from None
        if digest != cg["sha256"]:
            raise GeneratedCodeError(
                f"{gdir} is stale: it was made by the derivation in {cg_dir} "
                f"({', '.join(cg['files'])}) with sha256 {cg['sha256'][:12]}..., but those "
                f"sources have changed (sha256 {digest[:12]}...). Run `{cmd}`"
            )
    else:
        missing.append(f"derivation sources {cg_dir}")
    return missing
