"""Reading, writing and listing images the way COLMAP sees them.

Pixels are read ignoring EXIF orientation (COLMAP does the same), as RGB, RGBA or gray arrays of
``uint8`` or ``uint16``. Writes are atomic and keep the input's format; EXIF is carried over.
"""

from __future__ import annotations

import io
import logging
import os
import re
import struct
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..core import atomic
from ..core.errors import InputError

log = logging.getLogger(__name__)

#: Formats read and written (by lower-case suffix).
SUPPORTED_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")
#: Image formats recognised but not supported: named in an error rather than silently ignored.
UNSUPPORTED_SUFFIXES = (
    ".bmp", ".gif", ".webp", ".heic", ".heif", ".avif", ".jp2", ".exr", ".dng", ".cr2", ".cr3",
    ".nef", ".arw", ".orf", ".rw2", ".raf", ".pgm", ".ppm",
)
_MAGIC = {b"\xff\xd8\xff": "JPEG", b"\x89PNG\r\n\x1a\n": "PNG", b"II*\x00": "TIFF",
          b"MM\x00*": "TIFF"}
_READ_FLAGS = cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION


@dataclass
class ImageScan:
    """What :func:`scan_images` found: usable image names and rejected files with the reason."""

    folder: Path
    names: list[str] = field(default_factory=list)
    rejected: list[tuple[str, str]] = field(default_factory=list)


def scan_images(folder: str | Path, *, case_twins: bool = False) -> ImageScan:
    """List the images below ``folder`` as sorted POSIX paths relative to it (COLMAP's names).

    Hidden files and folders are skipped; other non-image files are ignored. Files with an image
    suffix that cannot be used (unsupported format, broken or looping symlink) are listed in
    ``rejected``. Folder symlinks are followed once (loops are cut). Names are kept exactly as
    the file system gives them (no Unicode normalisation, spaces and quotes included).

    ``case_twins``: whether two names that differ only by case may both be listed; say so only
    where the outputs made per image keep them apart (``Workspace.case_sensitive``).

    Raises
    ------
    InputError
        ``folder`` is missing or not a folder, holds no usable images, or, unless
        ``case_twins``, holds two images whose names differ only by case.
    """
    folder = Path(folder)
    if not folder.exists():
        raise InputError("input folder does not exist", folder)
    if not folder.is_dir():
        raise InputError("input is not a folder", folder)
    scan = ImageScan(folder)
    seen_dirs: set[tuple[int, int]] = set()

    def walk(directory: Path, prefix: str) -> None:
        try:
            st = directory.stat()
        except OSError:
            return
        if (st.st_dev, st.st_ino) in seen_dirs:
            return
        seen_dirs.add((st.st_dev, st.st_ino))
        try:
            entries = sorted(os.scandir(directory), key=lambda e: e.name)
        except OSError as err:
            scan.rejected.append((prefix or ".", f"cannot list folder: {err.strerror}"))
            return
        for entry in entries:
            if entry.name.startswith("."):
                continue
            name = prefix + entry.name
            suffix = os.path.splitext(entry.name)[1].lower()
            try:
                is_dir = entry.is_dir()
                is_file = entry.is_file()
            except OSError:
                is_dir = is_file = False
            if is_dir:
                walk(Path(entry.path), name + "/")
            elif suffix in SUPPORTED_SUFFIXES:
                if is_file:
                    scan.names.append(name)
                else:
                    scan.rejected.append((name, "broken or looping symbolic link"))
            elif suffix in UNSUPPORTED_SUFFIXES:
                scan.rejected.append(
                    (name, f"unsupported format {suffix} (use JPEG, PNG or TIFF)"))

    walk(folder, "")
    scan.names.sort()
    lower: dict[str, str] = {}
    for name in [] if case_twins else scan.names:
        other = lower.setdefault(name.lower(), name)
        if other != name:
            raise InputError(
                f"two images differ only by case ({other} and {name}), and the workspace's file "
                "system does not tell them apart; rename one", folder / name)
    if not scan.names:
        why = f"; {len(scan.rejected)} file(s) rejected, first: {scan.rejected[0][0]}: " \
              f"{scan.rejected[0][1]}" if scan.rejected else ""
        raise InputError(f"no JPEG, PNG or TIFF images found{why}", folder)
    return scan


def natural_key(name: str) -> list:
    """Sort key that orders ``frame_2`` before ``frame_10``."""
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]


def sequence_order(names: list[str], order_file: str | Path | None = None) -> list[str]:
    """The images in capture order: as listed in ``order_file``, else natural name order."""
    if not order_file:
        return sorted(names, key=natural_key)
    path = Path(order_file)
    try:
        listed = [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines()]
    except OSError as err:
        raise InputError(f"cannot read order file: {err.strerror}", path) from None
    listed = [n for n in listed if n and not n.startswith("#")]
    known = set(names)
    unknown = [n for n in listed if n not in known]
    if unknown:
        raise InputError(f"order file names {len(unknown)} image(s) not in the input folder, "
                         f"first {unknown[0]!r}", path)
    return list(dict.fromkeys(listed))


def read_image(path: str | Path, *, at_least: int | None = None) -> np.ndarray:
    """Read an image's pixels as stored, ignoring EXIF orientation.

    ``at_least``: the caller will downscale to this long side, so a JPEG may be decoded at
    1/2, 1/4 or 1/8 size (libjpeg's DCT scaling) as long as its long side stays >= ``at_least``.
    Memory then stays proportional to ``at_least``, not to the image: a 100 MP photo costs what
    a 1.5 MP one does. The pixels differ slightly from a full decode followed by a resize, so
    the features of a reconstruction never use it.

    Returns
    -------
    ndarray
        ``(H, W)`` gray, ``(H, W, 3)`` RGB or ``(H, W, 4)`` RGBA; ``uint8`` or ``uint16``.
        Palette images come back as RGB.

    Raises
    ------
    InputError
        Unreadable, empty, not an image, corrupt or truncated; the message names the file.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:  # not np.fromfile: it trusts st_size, which may be 0
            data = np.frombuffer(f.read(), np.uint8)
    except OSError as err:
        raise InputError(f"cannot read: {err.strerror or err}", path) from None
    if at_least is not None and data[:3].tobytes() == b"\xff\xd8\xff":
        reduced = _decode_reduced_jpeg(data, at_least)
        if reduced is not None:
            return reduced
    return decode_image(data, path)


_REDUCED = {2: (cv2.IMREAD_REDUCED_COLOR_2, cv2.IMREAD_REDUCED_GRAYSCALE_2),
            4: (cv2.IMREAD_REDUCED_COLOR_4, cv2.IMREAD_REDUCED_GRAYSCALE_4),
            8: (cv2.IMREAD_REDUCED_COLOR_8, cv2.IMREAD_REDUCED_GRAYSCALE_8)}


def _decode_reduced_jpeg(data: np.ndarray, at_least: int) -> np.ndarray | None:
    """A JPEG decoded at the smallest DCT scale keeping its long side >= ``at_least``; ``None``
    when no reduction applies or the header cannot be read (the full decode then reports)."""
    from PIL import Image

    try:
        with warnings.catch_warnings():  # only the header is read: no decompression bomb
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data.tobytes())) as im:
                (w, h), mode = im.size, im.mode
    except Exception:
        return None
    factor = next((k for k in (8, 4, 2) if max(w, h) // k >= at_least), None)
    if factor is None:
        return None
    color, gray = _REDUCED[factor]
    try:
        img = cv2.imdecode(data, (gray if mode == "L" else color) | cv2.IMREAD_IGNORE_ORIENTATION)
    except cv2.error:  # the full decode then names the problem
        return None
    if img is None or img.size == 0:
        return None
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def decode_image(data: bytes | np.ndarray, path: str | Path) -> np.ndarray:
    """Decode encoded image bytes (see :func:`read_image`); ``path`` is used in messages."""
    buf = np.frombuffer(data, np.uint8) if isinstance(data, bytes) else data
    if buf.size == 0:
        raise InputError("empty file (0 bytes)", path)
    head = buf[:8].tobytes()
    kind = next((k for magic, k in _MAGIC.items() if head.startswith(magic)), None)
    if kind is None:
        raise InputError("not a JPEG, PNG or TIFF image (unrecognised content)", path)
    try:
        img = cv2.imdecode(buf, _READ_FLAGS)
    except cv2.error as err:  # OpenCV asserts on what it will not decode, e.g. a huge size
        if "CV_IO_MAX_IMAGE_PIXELS" in str(err):
            raise InputError(f"{kind} header declares an image too large to decode (damaged "
                             "header?)", path) from None
        raise InputError(f"corrupt or truncated {kind} file", path) from None
    if img is None or img.size == 0:
        raise InputError(f"corrupt or truncated {kind} file", path)
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(f"unsupported pixel type {img.dtype} (8- or 16-bit images only)", path)
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2RGBA if img.shape[2] == 4 else cv2.COLOR_BGR2RGB
        img = cv2.cvtColor(img, code)
    return img


def encode_image(img: np.ndarray, suffix: str, *, jpeg_quality: int = 95,
                 exif: bytes | None = None, full_chroma: bool = False,
                 comment: str | None = None) -> bytes:
    """Encode an RGB/RGBA/gray array for ``suffix`` (``.jpg``, ``.png``, ``.tif``) with EXIF.

    ``full_chroma`` writes JPEG without chroma subsampling (4:4:4): colormaps put detail into
    hue, which 4:2:0 subsampling would blur. ``comment`` is stored as a PNG ``tEXt`` chunk
    (keyword ``Comment``) or a JPEG ``COM`` segment; :func:`read_comment` reads it back.
    """
    suffix = suffix.lower()
    if img.ndim == 3:
        code = cv2.COLOR_RGBA2BGRA if img.shape[2] == 4 else cv2.COLOR_RGB2BGR
        img = cv2.cvtColor(img, code)
    if suffix in (".jpg", ".jpeg"):
        if img.dtype != np.uint8:  # JPEG is 8-bit: keep the top byte
            img = (img >> 8).astype(np.uint8)
        if img.ndim == 3 and img.shape[2] == 4:  # JPEG has no alpha
            img = img[..., :3]
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
        if full_chroma:
            params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
    else:
        params = []
    ok, buf = cv2.imencode(".tif" if suffix == ".tiff" else suffix, img, params)
    if not ok:
        raise InputError(f"cannot encode image as {suffix}")
    data = buf.tobytes()
    if exif and suffix in (".tif", ".tiff") and img.dtype != np.uint8 and img.ndim == 3:
        # Pillow reads 16-bit colour TIFFs as 8-bit: re-saving through it would lose bits.
        log.warning("EXIF is not copied into 16-bit colour TIFF images")
    elif exif:
        data = _with_exif(data, suffix, exif)
    if comment is not None:
        data = _with_comment(data, suffix, comment.encode("latin-1"))
    return data


def _with_comment(data: bytes, suffix: str, text: bytes) -> bytes:
    if suffix in (".jpg", ".jpeg"):  # a COM segment right after SOI
        return data[:2] + b"\xff\xfe" + struct.pack(">H", len(text) + 2) + text + data[2:]
    if suffix == ".png":  # a tEXt chunk right after IHDR
        ihdr_end = 8 + 8 + struct.unpack(">I", data[8:12])[0] + 4
        body = b"tEXt" + b"Comment\x00" + text
        chunk = struct.pack(">I", len(body) - 4) + body
        chunk += struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
        return data[:ihdr_end] + chunk + data[ihdr_end:]
    raise ValueError(f"comments are written into JPEG and PNG only, not {suffix}")


def read_comment(path: str | Path) -> str | None:
    """The comment :func:`encode_image` wrote into a JPEG or PNG, or ``None`` (none, or not an
    image Pillow can open)."""
    from PIL import Image

    try:
        with warnings.catch_warnings():  # the header only: no decompression bomb
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as im:
                value = im.info.get("Comment", im.info.get("comment"))
    except Exception:
        return None
    if isinstance(value, bytes):
        value = value.decode("latin-1")
    return value


def write_image(path: str | Path, img: np.ndarray, *, jpeg_quality: int = 95,
                exif: bytes | None = None, full_chroma: bool = False,
                comment: str | None = None) -> Path:
    """Write ``img`` atomically in the format of ``path``'s suffix (see :func:`encode_image`)."""
    path = Path(path)
    atomic.write_bytes(path, encode_image(img, path.suffix, jpeg_quality=jpeg_quality, exif=exif,
                                          full_chroma=full_chroma, comment=comment))
    return path


# -- EXIF ------------------------------------------------------------------------------------------
def read_exif(path: str | Path) -> bytes | None:
    """The image's EXIF block (TIFF-structured bytes, no thumbnail), or ``None`` if it has none.

    Focal length, GPS, capture time, make and model are all kept; the thumbnail is dropped
    because it would show the unprocessed picture.
    """
    import piexif
    from PIL import Image

    try:
        with warnings.catch_warnings():  # metadata only: no decompression bomb
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as im:
                raw = im.info.get("exif")
                if raw is None and im.format == "TIFF":
                    exif = im.getexif()
                    raw = exif.tobytes() if len(exif) else None
    except Exception:  # Pillow cannot parse it: the pixel reader reports the real problem
        return None
    if not raw:
        return None
    if isinstance(raw, str):
        raw = raw.encode("latin-1")
    if raw.startswith(b"Exif\x00\x00"):
        raw = raw[6:]
    try:
        tags = piexif.load(raw)
        tags.pop("thumbnail", None)
        tags["1st"] = {}
        for tag in _TIFF_LAYOUT_TAGS:  # a TIFF's own layout, not metadata
            tags["0th"].pop(tag, None)
        return piexif.dump(tags)[6:]  # piexif.dump prefixes b"Exif\0\0"
    except Exception as err:
        log.warning("%s: EXIF could not be parsed and is not copied (%s)", path, err)
        return None


# Image-structure tags of a TIFF's first IFD (size, strips, tiles, compression, sample format).
_TIFF_LAYOUT_TAGS = (254, 256, 257, 258, 259, 262, 273, 277, 278, 279, 284, 317, 322, 323, 324,
                     325, 338, 339)


def _with_exif(data: bytes, suffix: str, exif: bytes) -> bytes:
    """Embed ``exif`` (TIFF-structured bytes) into encoded JPEG/PNG/TIFF ``data``."""
    if suffix in (".jpg", ".jpeg"):
        import piexif

        out = io.BytesIO()
        piexif.insert(b"Exif\x00\x00" + exif, data, out)
        return out.getvalue()
    if suffix == ".png":  # an eXIf chunk right after IHDR (PNG 1.5 extension)
        ihdr_end = 8 + 8 + struct.unpack(">I", data[8:12])[0] + 4
        chunk = struct.pack(">I", len(exif)) + b"eXIf" + exif
        chunk += struct.pack(">I", zlib.crc32(chunk[4:]) & 0xFFFFFFFF)
        return data[:ihdr_end] + chunk + data[ihdr_end:]
    return _tiff_with_exif(data, exif)


def _tiff_with_exif(data: bytes, exif: bytes) -> bytes:
    """Re-save a TIFF (not 16-bit colour: see :func:`encode_image`) with Pillow to carry EXIF."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        if im.mode not in ("L", "RGB", "RGBA", "I;16"):
            log.warning("EXIF is not copied into %s TIFF images", im.mode)
            return data
        im.load()
        tags = Image.Exif()
        tags.load(exif)
        out = io.BytesIO()
        im.save(out, format="TIFF", exif=tags, compression="raw")  # Pillow's own writer
        return out.getvalue()
