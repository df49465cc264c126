"""An FMU's zip archive checked before anything reads or unpacks it (:func:`check_archive`).

An FMU is a zip file from somewhere else.  Before fmpy reads its
``modelDescription.xml`` or :func:`ilc.plant.instance.unpacked` extracts it
into the FMU cache, its central directory is checked against limits that no
FMU of a real machine comes near, so that a hostile or damaged archive is one
line naming the entry, not a traceback from fmpy or a full disk:

* entry names: relative, forward slashes, no ``..`` part, no drive letter,
  no control character, at most :data:`MAX_NAME` characters;
* no symbolic links (the Unix mode in the entry's external attributes);
* at most :data:`MAX_ENTRIES` entries;
* at most :data:`MAX_TOTAL` bytes unpacked, and an unpacked size at most
  :data:`MAX_RATIO` times the compressed size for every entry larger than
  :data:`RATIO_FLOOR` (a zip bomb: a few MB that unpack to GBs).

The sizes are those the central directory declares; :mod:`zipfile` never
extracts more than the declared size of an entry (it stops and fails the CRC
check), so checking the declaration bounds what reaches the disk.
"""

from __future__ import annotations

import stat
import zipfile
from pathlib import Path, PurePosixPath

from ilc.errors import FmuError


class ArchiveError(FmuError):
    """An FMU's zip breaks a limit of :func:`check_archive` (or is no zip)."""

#: the most entries an FMU may have (binaries, sources, resources)
MAX_ENTRIES = 10_000
#: the most bytes an FMU may unpack to (sum of the entries' declared sizes)
MAX_TOTAL = 2 * 1024 ** 3
#: the largest unpacked / compressed ratio of one entry (text compresses 5-20x; a bomb 1000x)
MAX_RATIO = 200
#: entries up to this unpacked size are not held to MAX_RATIO (a page of zeros compresses 1000x)
RATIO_FLOOR = 1024 ** 2
#: the longest entry name
MAX_NAME = 1024


def _name_problem(name: str) -> str | None:
    """What is wrong with an entry name, or None."""
    if not name:
        return "an empty name"
    if len(name) > MAX_NAME:
        return f"a name of {len(name)} characters (at most {MAX_NAME})"
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        return "a control character in its name"
    if "\\" in name:
        return "a backslash in its name (zip paths use forward slashes)"
    if name.startswith("/") or (len(name) >= 2 and name[1] == ":"):
        return "an absolute path"
    if ".." in PurePosixPath(name).parts:
        return "a '..' part (it would be unpacked outside the FMU's folder)"
    return None


def _is_symlink(info: zipfile.ZipInfo) -> bool:
    return info.create_system == 3 and stat.S_ISLNK(info.external_attr >> 16)


def check_archive(fmu_path: Path | str) -> None:
    """Refuse an FMU whose zip breaks one of the limits of the module docstring (:class:`FmuError`).

    A file that is not a zip at all is refused too.  Reads the central directory only.
    """
    path = Path(fmu_path)
    refuse = "the FMU is refused before anything is unpacked; get an FMU exported by a modelling tool"
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
    except zipfile.BadZipFile as exc:
        raise ArchiveError(f"{path}: expected an FMU (a zip archive), found a file that is not one ({exc})") from None
    except OSError as exc:
        raise ArchiveError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    if len(infos) > MAX_ENTRIES:
        raise ArchiveError(f"{path}: expected at most {MAX_ENTRIES} entries in the FMU, found {len(infos)}; {refuse}")
    total = 0
    for info in infos:
        name = info.filename
        problem = _name_problem(name)
        if problem is not None:
            raise ArchiveError(f"{path}: entry {name[:80]!r}: expected a relative path inside the FMU, "
                           f"found {problem}; {refuse}")
        if _is_symlink(info):
            raise ArchiveError(f"{path}: entry {name[:80]!r}: expected a file or folder, found a symbolic link; {refuse}")
        size = int(info.file_size)
        if size > RATIO_FLOOR and size > MAX_RATIO * max(int(info.compress_size), 1):
            raise ArchiveError(f"{path}: entry {name[:80]!r}: expected a compression ratio of at most {MAX_RATIO}, "
                           f"found {size} bytes packed into {info.compress_size} "
                           f"({size / max(info.compress_size, 1):.0f}x, a zip bomb); {refuse}")
        total += size
        if total > MAX_TOTAL:
            raise ArchiveError(f"{path}: expected at most {MAX_TOTAL} bytes unpacked, found more (the entries "
                               f"up to {name[:80]!r} alone declare {total} bytes); {refuse}")
