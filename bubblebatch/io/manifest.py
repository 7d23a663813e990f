"""The run folder's manifest: every file a run of this tool wrote into it, so that --overwrite removes
those and nothing else.

``manifest.txt`` holds a header line ``# bubblebatch run of shot <name>`` and then one path a line,
relative to the run folder, appended *before* the file is written (a run killed mid-write never leaves
a file of its own unlisted). A file is the tool's when it is listed and carries the tool's naming for
that shot (``OWN_NAMES``); a temporary file of the atomic writer counts with the file it was becoming.
A run folder from before manifests (run.json, no manifest) is judged by the naming alone.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

NAME = "manifest.txt"
_HEADER = "# bubblebatch run of shot "
TOP_FILES = ("run.json", "shot.toml", "status.json", "stats.jsonl", "preview.png", NAME)
OWN_DIRS = ("checkpoints", "cache", "vdb", "particles")
_TMP = re.compile(r"^\.(?P<stem>.+)\.tmp\d+-[0-9a-f]{8}(?P<suffix>\.[^.]*)?$")  # bubblebatch.io.atomic's


def own_names(shot: str) -> re.Pattern:
    """The relative paths a run of shot ``shot`` writes (frames have 4 digits or more)."""
    s = re.escape(shot)
    return re.compile("|".join([
        "|".join(re.escape(n) for n in TOP_FILES),
        r"checkpoints/ckpt\.\d{6}\.\d{9}\.h5",
        rf"cache/{s}\.\d{{4,}}\.h5",
        rf"vdb/{s}\.\d{{4,}}\.vdb",
        rf"particles/{s}\.\d{{4,}}\.(usdc|ply)",
    ]))


def final_name(rel: str) -> str:
    """The file an atomic writer's temporary ``rel`` was becoming (``rel`` itself for other files)."""
    folder, _, name = rel.rpartition("/")
    m = _TMP.match(name)
    if not m:
        return rel
    return (folder + "/" if folder else "") + m.group("stem") + (m.group("suffix") or "")


def start(run_dir: Path, shot: str) -> None:
    """A new manifest for a run of ``shot`` (replacing any older one)."""
    (Path(run_dir) / NAME).write_text(f"{_HEADER}{shot}\n", encoding="utf-8")


def record(run_dir: Path, paths) -> None:
    """Add ``paths`` (inside ``run_dir``) to its manifest, if it keeps one."""
    run_dir = Path(run_dir)
    m = run_dir / NAME
    if not m.exists():
        return
    lines = "".join(Path(os.path.relpath(p, run_dir)).as_posix() + "\n" for p in paths)
    with open(m, "a", encoding="utf-8") as f:  # appends of a few lines are atomic on local filesystems
        f.write(lines)


def read(run_dir: Path) -> tuple[str | None, set[str] | None]:
    """(shot name, listed paths) of the folder's manifest; (None, None) without one."""
    try:
        text = (Path(run_dir) / NAME).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None, None
    lines = text.splitlines()
    shot = lines[0][len(_HEADER):].strip() if lines and lines[0].startswith(_HEADER) else None
    return shot, {ln.strip() for ln in lines[1:] if ln.strip() and not ln.startswith("#")}


def _files(run_dir: Path) -> list[str]:
    out = []
    for root, dirs, files in os.walk(run_dir):
        dirs.sort()
        for f in sorted(files):
            out.append(Path(os.path.relpath(os.path.join(root, f), run_dir)).as_posix())
    return out


def owned(run_dir: Path, shot: str | None) -> tuple[list[str], list[str]]:
    """(the files of ``run_dir`` a run of this tool wrote, everything else), as relative paths.

    ``shot``: the shot of the run the folder holds (its run.json's), used when the manifest has none.
    """
    listed_shot, listed = read(run_dir)
    shot = listed_shot or shot
    names = own_names(shot) if shot else re.compile("|".join(re.escape(n) for n in TOP_FILES))
    ours, others = [], []
    for rel in _files(run_dir):
        final = final_name(rel)
        mine = names.fullmatch(final) is not None and (listed is None or final in listed or final == NAME)
        (ours if mine else others).append(rel)
    return ours, others


def remove_owned(run_dir: Path, shot: str | None) -> list[str]:
    """Remove the files a run of this tool wrote (``owned``), and its folders left empty; returns the
    relative paths of everything that stays."""
    run_dir = Path(run_dir)
    ours, others = owned(run_dir, shot)
    for rel in sorted(ours, key=lambda r: r == NAME):  # the manifest last: a second try still finds the rest
        (run_dir / rel).unlink(missing_ok=True)
    for d in OWN_DIRS:
        p = run_dir / d
        if p.is_dir() and not any(p.iterdir()):
            p.rmdir()
    return others
