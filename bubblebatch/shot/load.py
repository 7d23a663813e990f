"""Read a shot file, apply ``--set`` overrides, validate, and hash the result."""

from __future__ import annotations

import copy
import hashlib
import json
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ShotError
from .schema import SECTION_BY_NAME
from .validate import validate_document


@dataclass
class Shot:
    """A validated shot: the verbatim text, the overrides and the resolved configuration."""

    path: Path  # where the shot was read from (paths inside resolve against path.parent)
    text: str
    overrides: list[str]
    cfg: dict[str, Any]
    hash: str = field(default="")

    def __post_init__(self):
        if not self.hash:
            self.hash = config_hash(self.cfg)

    def __getitem__(self, section: str):
        return self.cfg[section]

    @property
    def name(self) -> str:
        return self.cfg["shot"]["name"]


def config_hash(cfg: dict) -> str:
    """SHA-256 of the resolved configuration, independent of comments, key order and formatting.

    Left out: the run directory (output.dir), so that a run moved to another folder still resumes, and
    shot.frame_end, since running a shot further is the same simulation (``resume --frames :END``).
    Added: the SHA-256 of every file the shot reads (meshes, fonts), so an edited mesh is a different shot.
    """
    c = copy.deepcopy(cfg)
    c["output"].pop("dir", None)
    c["shot"].pop("frame_end", None)
    c["files_sha256"] = {p: _file_sha256(p) for p in shot_files(cfg)}
    blob = json.dumps(c, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def shot_files(cfg: dict) -> list[str]:
    """Every file a resolved shot reads: water meshes and colliders, emitter and target meshes, fonts."""
    files = list(cfg["water"]["meshes"]) + list(cfg["water"]["colliders"])
    files += [e["mesh"] for e in cfg["emitters"] if e.get("mesh")]
    files += [t[k] for t in cfg["targets"] for k in ("mesh", "font") if t.get(k)]
    return sorted(set(files))


def _file_sha256(path: str) -> str:
    try:
        with open(path, "rb") as f:
            return hashlib.file_digest(f, "sha256").hexdigest()
    except OSError:
        return "unreadable"


_OVERRIDE = re.compile(r"^([A-Za-z_]+)(?:\[(\d+)\]|\.(\d+))?\.([A-Za-z_][A-Za-z0-9_]*)=(.*)$", re.S)


def toml_string(s: str) -> str:
    """``s`` as a TOML basic string, for building ``--set`` overrides from paths."""
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word is a string: --set shot.name=take2


def apply_overrides(doc: dict, overrides: list[str], label: str) -> list[str]:
    """Apply ``section.key=value`` (or ``emitters[0].key=value``) to the parsed document."""
    problems = []
    for item in overrides:
        m = _OVERRIDE.match(item.strip())
        if not m:
            problems.append(f"{label}: --set {item}: expected section.key=value (or emitters[0].key=value)")
            continue
        section, idx_a, idx_b, key, raw = m.groups()
        idx = idx_a if idx_a is not None else idx_b
        sec = SECTION_BY_NAME.get(section)
        if sec is None:
            problems.append(f"{label}: --set {section}.{key}: unknown section")
            continue
        value = _parse_value(raw)
        if sec.array:
            tables = doc.setdefault(section, [])
            i = int(idx) if idx is not None else 0
            if i >= len(tables):
                problems.append(f"{label}: --set {section}[{i}].{key}: the shot has only {len(tables)} {section}")
                continue
            tables[i][key] = value
        else:
            doc.setdefault(section, {})[key] = value
    return problems


def _toml_error_line(err: tomllib.TOMLDecodeError) -> str:
    msg = str(err)
    m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
    if m:
        return f"line {m.group(1)}, column {m.group(2)}: {msg[:m.start()].strip()}"
    return msg


def parse_shot_text(text: str, path: Path, overrides: list[str] | None = None,
                    base_dir: Path | None = None) -> Shot:
    """Parse and validate; relative paths resolve against ``base_dir`` (default: the shot's folder)."""
    label = str(path)
    overrides = list(overrides or [])
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ShotError([f"{label}: {_toml_error_line(err)}"]) from None
    problems = apply_overrides(doc, overrides, label)
    cfg, more = validate_document(doc, (base_dir or path.parent).resolve())
    problems += [f"{label}: {p}" for p in more]
    if problems:
        raise ShotError(problems)
    return Shot(path=path, text=text, overrides=overrides, cfg=cfg)


def load_shot(path: str | Path, overrides: list[str] | None = None) -> Shot:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ShotError([f"{path}: shot file not found"]) from None
    except (OSError, UnicodeDecodeError) as err:
        raise ShotError([f"{path}: cannot read shot file ({err.__class__.__name__}: {err})"]) from None
    return parse_shot_text(text, path, overrides)
