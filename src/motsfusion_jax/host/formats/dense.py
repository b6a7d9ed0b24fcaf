"""Dense per-pixel files: PNG images, optical flow (.flo, KITTI flow PNG), depth and disparity.

* Middlebury ``.flo``: float32 magic 202021.25, int32 width, int32 height, then
  ``height x width x 2`` float32 (u, v); values above 1e9 mean "unknown".
* KITTI flow PNG: 16-bit RGB, ``u = (R - 2^15) / 64``, ``v = (G - 2^15) / 64``,
  ``B`` = 1 where the flow is valid.
* KITTI disparity PNG: 16-bit, ``disparity = value / 256``, 0 = invalid; depth is
  ``z = f * b / disparity``.
* KITTI depth PNG: 16-bit, ``depth = value / 256`` metres, 0 = invalid.
* ``.npy`` (a ``height x width`` float array, non-positive or non-finite = invalid)
  and ``.npz`` (``depth`` and optionally a boolean ``valid``).

Readers return ``(values, valid)``; invalid values are set to 0.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from ..errors import FormatError
from ..textfile import write_bytes_atomic

FLO_MAGIC = 202021.25
FLO_UNKNOWN = 1e9
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_MAX_SIDE = 1 << 15
#: The most pixels a per-frame file may hold (KITTI's have 0.47 M); checked from headers before decoding.
MAX_PIXELS = 1 << 24


def _check_image_size(path, height: int, width: int, what: str) -> None:
    if not (0 < width < _MAX_SIDE and 0 < height < _MAX_SIDE) or height * width > MAX_PIXELS:
        raise FormatError(path, f"implausible {what} size {height}x{width} (at most {MAX_PIXELS} pixels; KITTI's are 375x1242)")


def _read_bytes(path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as err:
        raise FormatError(path, f"cannot read the file: {err.strerror or err}") from None


def _check_png_chunks(path, data: bytes) -> None:
    """Walk the PNG chunks: signature, every CRC, IHDR first, IEND last; else FormatError."""
    if not data.startswith(_PNG_SIGNATURE):
        raise FormatError(path, "not a PNG file (bad signature)")
    pos, first = len(_PNG_SIGNATURE), True
    while True:
        if pos + 8 > len(data):
            raise FormatError(path, "truncated PNG: ends before its IEND chunk")
        length, kind = struct.unpack(">I4s", data[pos : pos + 8])
        end = pos + 8 + length + 4
        if end > len(data):
            raise FormatError(path, f"truncated PNG: chunk {kind!r} runs past the end of the file")
        crc = struct.unpack(">I", data[end - 4 : end])[0]
        if zlib.crc32(data[pos + 4 : end - 4]) & 0xFFFFFFFF != crc:
            raise FormatError(path, f"corrupt PNG: CRC mismatch in chunk {kind!r}")
        if first and kind != b"IHDR":
            raise FormatError(path, "corrupt PNG: first chunk is not IHDR")
        if first:
            if length < 8:
                raise FormatError(path, "corrupt PNG: IHDR chunk too short")
            width, height = struct.unpack(">II", data[pos + 8 : pos + 16])
            _check_image_size(path, height, width, "PNG")
        first = False
        if kind == b"IEND":
            return
        pos = end


def read_png(path, *, channels: int, dtype) -> np.ndarray:
    """Decode a checked PNG; ``channels`` 1 gives ``(h, w)``, 3 gives ``(h, w, 3)`` in BGR order."""
    data = _read_bytes(path)
    _check_png_chunks(path, data)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise FormatError(path, "PNG could not be decoded")
    have = 1 if image.ndim == 2 else image.shape[2]
    if have != channels or image.dtype != np.dtype(dtype):
        raise FormatError(path, f"expected a {channels}-channel {np.dtype(dtype)} PNG, got {have} channel(s) of {image.dtype}")
    return image


def write_png(path, image: np.ndarray, compression: int | None = None) -> None:
    """Encode and write atomically; ``compression`` 0 (stored: fastest to write and read, largest) .. 9,
    None for OpenCV's default (docs/scenes.md measures the trade)."""
    if compression is not None and not 0 <= compression <= 9:
        raise ValueError(f"PNG compression must be 0 .. 9, got {compression}")
    params = [] if compression is None else [cv2.IMWRITE_PNG_COMPRESSION, int(compression)]
    ok, buf = cv2.imencode(".png", image, params)
    if not ok:
        raise ValueError(f"OpenCV could not encode an image of shape {image.shape} and dtype {image.dtype}")
    write_bytes_atomic(path, buf.tobytes())


# ------------------------------------------------------------------ flow


def read_flo(path) -> tuple[np.ndarray, np.ndarray]:
    """Middlebury ``.flo``: ``(flow (h, w, 2) float32, valid (h, w) bool)``."""
    data = _read_bytes(path)
    if len(data) < 12:
        raise FormatError(path, f"truncated .flo: {len(data)} bytes, the header alone has 12")
    magic, width, height = struct.unpack("<fii", data[:12])
    if magic != np.float32(FLO_MAGIC):
        raise FormatError(path, f"not a .flo file (magic {magic!r}, expected {FLO_MAGIC})")
    _check_image_size(path, height, width, ".flo")
    expected = 12 + width * height * 8
    if len(data) != expected:
        raise FormatError(path, f"truncated or padded .flo: {len(data)} bytes, a {width}x{height} flow has {expected}")
    flow = np.frombuffer(data, "<f4", offset=12).reshape(height, width, 2).astype(np.float32)
    valid = np.all(np.isfinite(flow) & (np.abs(flow) < FLO_UNKNOWN), axis=-1)
    return np.where(valid[..., None], flow, 0.0).astype(np.float32), valid


def write_flo(path, flow: np.ndarray, valid: np.ndarray | None = None) -> None:
    flow = np.asarray(flow, np.float32)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"flow must have shape (height, width, 2), got {flow.shape}")
    if valid is not None:
        flow = np.where(np.asarray(valid)[..., None], flow, np.float32(2 * FLO_UNKNOWN))
    height, width = flow.shape[:2]
    header = struct.pack("<fii", FLO_MAGIC, width, height)
    write_bytes_atomic(path, header + flow.astype("<f4").tobytes())


def read_kitti_flow_png(path) -> tuple[np.ndarray, np.ndarray]:
    """KITTI 16-bit flow PNG: ``(flow (h, w, 2) float32, valid (h, w) bool)``."""
    bgr = read_png(path, channels=3, dtype=np.uint16)
    valid = bgr[..., 0] > 0
    flow = bgr[..., 2:0:-1].astype(np.float32)  # (R, G) = (u, v), in place from here (a third of the time of temporaries)
    flow -= 32768.0
    flow *= 1.0 / 64.0  # exact: a power of two
    flow[~valid] = 0.0
    return flow, valid


def write_kitti_flow_png(path, flow: np.ndarray, valid: np.ndarray | None = None, compression: int | None = None) -> None:
    flow = np.asarray(flow, np.float64)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"flow must have shape (height, width, 2), got {flow.shape}")
    valid = np.ones(flow.shape[:2], bool) if valid is None else np.asarray(valid, bool)
    encoded = np.clip(np.round(flow * 64.0 + 32768.0), 0, 65535).astype(np.uint16)
    bgr = np.stack([valid.astype(np.uint16), encoded[..., 1], encoded[..., 0]], axis=-1)
    write_png(path, bgr, compression)


def read_flow(path) -> tuple[np.ndarray, np.ndarray]:
    """Flow by extension: ``.flo`` or KITTI ``.png``."""
    suffix = Path(path).suffix.lower()
    if suffix == ".flo":
        return read_flo(path)
    if suffix == ".png":
        return read_kitti_flow_png(path)
    raise FormatError(path, f"unknown flow format {suffix!r} (expected .flo or .png)")


# ------------------------------------------------------------------ depth


def read_depth_png(path) -> tuple[np.ndarray, np.ndarray]:
    """KITTI 16-bit depth PNG (value / 256 metres, 0 = invalid)."""
    raw = read_png(path, channels=1, dtype=np.uint16)
    valid = raw > 0
    return (raw.astype(np.float32) / 256.0), valid


def write_depth_png(path, depth: np.ndarray, valid: np.ndarray | None = None, compression: int | None = None) -> None:
    depth = np.asarray(depth, np.float64)
    valid = np.isfinite(depth) & (depth > 0) if valid is None else np.asarray(valid, bool)
    raw = np.clip(np.round(np.where(valid, depth, 0.0) * 256.0), 0, 65535).astype(np.uint16)
    write_png(path, raw, compression)


def read_disparity_png(path, *, focal: float, baseline: float) -> tuple[np.ndarray, np.ndarray]:
    """KITTI 16-bit disparity PNG converted to depth ``z = f * b / d`` (0 = invalid)."""
    if not (focal > 0 and baseline > 0):
        raise ValueError(f"focal and baseline must be positive, got {focal} and {baseline}")
    raw = read_png(path, channels=1, dtype=np.uint16)
    valid = raw > 0
    # z = f b / (raw / 256) = 256 f b / raw: scaling by 256 is exact, so this is the same float64 quotient
    depth = np.zeros(raw.shape, np.float64)
    np.divide(256.0 * focal * baseline, raw, out=depth, where=valid)
    return depth.astype(np.float32), valid


def write_disparity_png(path, depth: np.ndarray, *, focal: float, baseline: float, valid: np.ndarray | None = None,
                        compression: int | None = None) -> None:
    depth = np.asarray(depth, np.float64)
    valid = np.isfinite(depth) & (depth > 0) if valid is None else np.asarray(valid, bool)
    disparity = np.where(valid, focal * baseline / np.where(valid, depth, 1.0), 0.0)
    raw = np.clip(np.round(disparity * 256.0), 0, 65535).astype(np.uint16)
    write_png(path, np.where(valid & (raw == 0), 1, raw).astype(np.uint16), compression)


def _depth_from_array(path, depth, valid=None) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(depth, np.ndarray) or depth.ndim != 2 or depth.dtype.kind not in "fiu":
        raise FormatError(path, f"depth must be a 2-D numeric array, got {getattr(depth, 'shape', '?')} {getattr(depth, 'dtype', type(depth).__name__)}")
    # row-major whatever the file's order: the readers of a map index its flat pixels (a Fortran-order array is
    # the same image, another layout)
    depth = np.ascontiguousarray(depth, np.float32)
    ok = np.isfinite(depth) & (depth > 0)
    if valid is not None:
        if not isinstance(valid, np.ndarray) or valid.shape != depth.shape or valid.dtype != bool:
            raise FormatError(path, f"valid must be a boolean array of shape {depth.shape}")
        ok &= valid
    return np.ascontiguousarray(np.where(ok, depth, 0.0), np.float32), np.ascontiguousarray(ok)


def read_depth(path, *, focal: float | None = None, baseline: float | None = None, disparity: bool = False):
    """Depth by extension: ``.npy``, ``.npz``, or a KITTI depth (or, with ``disparity``, disparity) PNG."""
    suffix = Path(path).suffix.lower()
    if suffix == ".png":
        if disparity:
            if focal is None or baseline is None:
                raise ValueError("a disparity PNG needs the focal length and the baseline")
            return read_disparity_png(path, focal=focal, baseline=baseline)
        return read_depth_png(path)
    if suffix in (".npy", ".npz"):
        data = _read_bytes(path)
        _check_array_header(path, suffix, data)
        try:
            loaded = np.load(io.BytesIO(data), allow_pickle=False)
        except Exception as err:  # numpy raises many types for broken files
            raise FormatError(path, f"not a readable {suffix} file ({type(err).__name__}: {err})") from None
        if suffix == ".npy":
            return _depth_from_array(path, loaded)
        with loaded:
            if "depth" not in loaded.files:
                raise FormatError(path, f".npz must hold an array 'depth', has {loaded.files}")
            try:
                depth = loaded["depth"]
                valid = loaded["valid"] if "valid" in loaded.files else None
            except Exception as err:
                raise FormatError(path, f"broken array in .npz ({type(err).__name__}: {err})") from None
            return _depth_from_array(path, depth, valid)
    raise FormatError(path, f"unknown depth format {suffix!r} (expected .png, .npy or .npz)")


_NPY_MAGIC, _ZIP_MAGIC = b"\x93NUMPY", b"PK\x03\x04"


def _npy_shape(path, stream) -> tuple:
    try:
        version = np.lib.format.read_magic(stream)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, _ = read_header(stream)
    except Exception as err:  # numpy raises ValueError, OSError, SyntaxError ... for broken headers
        raise FormatError(path, f"broken .npy header ({type(err).__name__}: {err})") from None
    return shape


def _check_array_header(path, suffix: str, data: bytes) -> None:
    """The right container for the extension, and every array's size from its header, before anything is decompressed."""
    import zipfile

    if suffix == ".npy":
        if not data.startswith(_NPY_MAGIC):
            what = "a .npz archive" if data.startswith(_ZIP_MAGIC) else "not a .npy file"
            raise FormatError(path, f"{what} under a .npy name (.npy files start with \\x93NUMPY)")
        shapes = [_npy_shape(path, io.BytesIO(data))]
    else:
        if not data.startswith(_ZIP_MAGIC):
            what = "a .npy array" if data.startswith(_NPY_MAGIC) else "not a .npz archive"
            raise FormatError(path, f"{what} under a .npz name (.npz files are zip archives)")
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as archive:
                shapes = []
                for info in archive.infolist():
                    with archive.open(info) as member:
                        shapes.append(_npy_shape(f"{path} ({info.filename})", member))
        except FormatError:
            raise
        # zipfile raises ValueError too for a corrupt directory (a member's offset before the archive's start)
        except (zipfile.BadZipFile, OSError, EOFError, NotImplementedError, ValueError) as err:
            raise FormatError(path, f"not a readable .npz archive ({type(err).__name__}: {err})") from None
    for shape in shapes:
        if len(shape) == 2:
            _check_image_size(path, shape[0], shape[1], "depth array")
        elif int(np.prod(shape, dtype=np.float64)) > MAX_PIXELS:
            raise FormatError(path, f"implausible array of shape {shape}")


def write_depth_npy(path, depth: np.ndarray, valid: np.ndarray | None = None) -> None:
    """``.npy`` (depth only, 0 where invalid) or ``.npz`` (``depth`` and ``valid``) by extension."""
    depth = np.asarray(depth, np.float32)
    buf = io.BytesIO()
    if Path(path).suffix.lower() == ".npz":
        valid = np.isfinite(depth) & (depth > 0) if valid is None else np.asarray(valid, bool)
        np.savez_compressed(buf, depth=depth, valid=valid)
    else:
        if valid is not None:
            depth = np.where(valid, depth, 0.0).astype(np.float32)
        np.save(buf, depth)
    write_bytes_atomic(path, buf.getvalue())
