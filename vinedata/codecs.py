"""How the format stores its arrays (version 3): the codecs, and the PNG bytes of images.

Chosen by `benchmarks/bench_storage.py` (numbers in docs/synth.md, "Storage"):

- Every array that is not a camera image (disparity, labels, truth maps, masks,
  probabilities, clouds): HDF5's byte shuffle, then Zstd level 1 (`hdf5plugin`; level 5
  for the synthetic truth, written once). Lossless;
  on a full-resolution float32 disparity stack 9.4x smaller than raw (lzf: 3.8x), written
  at ~400 MB/s and read at ~600 MB/s on this machine (lzf: 170 and 280). Blosc2 with the
  same Zstd level and shuffle is as small but slower here (330 / 420 MB/s: its
  n-dimensional path), and with more than one thread it writes the same data as different
  bytes, which would break byte-identical resumes and merges.
- Camera images, in one of two encodings (attribute `encoding` of each image dataset):
  (the encoding names are `vinedata.format`'s PNG and PIXELS)
  * "png": the PNG bytes themselves, one per image, in a variable-length uint8 dataset
    (7,). `vine data convert` copies the release's files byte for byte: no decode, no
    re-encode, and the file is the size of the release's images.
  * "pixels": decoded RGB (7, H, W, 3), one Zstd level-5 stream per image. 1.07x the
    size of PNG at full resolution (8.8 vs 8.2 MB per image), read 3-4x faster (~31-36 vs
    ~120 ms); what `vine data synth` writes, and what `vine data convert --images pixels`
    writes when training speed matters more than conversion speed.

Importing this module registers the HDF5 filter (`hdf5plugin`), so every reader that
imports `vinedata.store` reads the files; other HDF5 readers need `import hdf5plugin` (or
HDF5_PLUGIN_PATH set to `hdf5plugin.PLUGIN_PATH`).
"""

from __future__ import annotations

import struct
import zlib

import hdf5plugin  # registers Zstd (and the other plugin filters) with HDF5
import numpy as np

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


# Zstd levels. 1 where writing speed counts (disparities and labels in a conversion, derived
# files); TRUTH_LEVEL for the synthetic ground-truth maps, written once; PIXEL_LEVEL for
# decoded images: at level 5 a full-resolution image is 8.8 MB (level 1: 9.7, its PNG 8.2)
# and still reads in ~31 ms (level 1: ~21 ms), written in ~250 ms (46 ms).
ARRAY_LEVEL = 1
TRUTH_LEVEL = 5
PIXEL_LEVEL = 5


def array_codec(level: int = ARRAY_LEVEL) -> dict:
    """h5py create_dataset keywords for non-image arrays: HDF5's byte shuffle, then Zstd."""
    return dict(hdf5plugin.Zstd(clevel=level), shuffle=True)


def pixel_codec(level: int = PIXEL_LEVEL) -> dict:
    """Keywords for decoded camera images (uint8): plain Zstd over the whole image.

    Not Blosc2: for a (1, H, W, 3) chunk its n-dimensional path reads a full-resolution
    image in ~50 ms, where one Zstd stream takes ~21-31 ms."""
    return dict(hdf5plugin.Zstd(clevel=level))


def png_structure(buf: bytes | np.ndarray) -> tuple[str | None, tuple[int, int, int, int, int]]:
    """(problem, (height, width, bit depth, colour type, interlace)) of PNG bytes.

    Walks the chunks and checks every CRC (zlib.crc32, GB/s: no pixel is decoded), so a
    truncated or bit-flipped file is caught without decoding it; problem is None for a
    complete file with IHDR first and IEND last.
    """
    b = memoryview(buf if isinstance(buf, (bytes, bytearray)) else np.frombuffer(buf, np.uint8))
    header = (0, 0, 0, 0, 0)
    if len(b) < 8 or bytes(b[:8]) != _PNG_SIGNATURE:
        return "not a PNG (bad signature)", header
    pos, first = 8, True
    while pos + 12 <= len(b):
        length, kind = struct.unpack(">I4s", b[pos:pos + 8])
        name = kind.decode("latin-1")
        end = pos + 12 + length
        if end > len(b):
            return f"truncated PNG (chunk {name!r} runs past the end)", header
        if zlib.crc32(b[pos + 4:end - 4]) != struct.unpack(">I", b[end - 4:end])[0]:
            return f"corrupt PNG (CRC mismatch in chunk {name!r})", header
        if first:
            if kind != b"IHDR" or length != 13:
                return "not a PNG (first chunk is not IHDR)", header
            w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", b[pos + 8:pos + 21])
            header, first = (h, w, depth, colour, interlace), False
        if kind == b"IEND":
            return None, header
        pos = end
    return "truncated PNG (no IEND chunk)", header


def png_problem(buf: bytes | np.ndarray, expect_hw: tuple[int, int] | None = None) -> str | None:
    """None when `buf` is a complete 8-bit RGB, non-interlaced PNG of the given (height,
    width) (what encoding "png" stores), else why not."""
    problem, (h, w, depth, colour, interlace) = png_structure(buf)
    if problem:
        return problem
    if not is_rgb8(depth, colour, interlace):
        return f"PNG is not 8-bit RGB (bit depth {depth}, colour type {colour}, interlace {interlace})"
    if expect_hw is not None and (h, w) != tuple(expect_hw):
        return f"image is {w}x{h}, expected {expect_hw[1]}x{expect_hw[0]}"
    return None


def is_rgb8(depth: int, colour: int, interlace: int) -> bool:
    return depth == 8 and colour == 2 and interlace == 0


def encode_png(rgb: np.ndarray, level: int = 1) -> np.ndarray:
    """PNG bytes (uint8 array) of an RGB image, as OpenCV writes them (BGR on disk order)."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]),
                           [cv2.IMWRITE_PNG_COMPRESSION, level])
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.reshape(-1)


def decode_png(buf: np.ndarray) -> np.ndarray:
    """RGB uint8 (H, W, 3) from PNG bytes; ValueError when they do not decode."""
    import cv2

    img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError("PNG does not decode")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB, dst=img)


class PngStack:
    """The PNG files of one camera over the slider positions, as bytes: what a writer stores
    verbatim (encoding "png"). `shape` is the decoded stack's, (n, H, W, 3)."""

    def __init__(self, buffers: list[np.ndarray], height: int, width: int):
        self.buffers = [np.frombuffer(b, np.uint8) for b in buffers]
        self.shape = (len(self.buffers), int(height), int(width), 3)

    @property
    def nbytes(self) -> int:
        return int(sum(b.nbytes for b in self.buffers))

    def __len__(self) -> int:
        return len(self.buffers)


__all__ = ["PngStack", "array_codec", "decode_png", "encode_png", "is_rgb8", "pixel_codec",
           "png_problem", "png_structure"]
