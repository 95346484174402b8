"""Tests of phongfit.io: image formats and encodings, metadata, atomic writes, MTL."""

from __future__ import annotations

import json
import os

import numpy as np
import OpenImageIO as oiio
import pytest

from phongfit.errors import InputError
from phongfit.io import (
    atomic_write_text,
    atomic_write_texts,
    quantisation_width,
    read_image,
    read_metadata,
    read_mtl,
    srgb_decode,
    srgb_encode,
    write_image,
    write_mtl,
)

# Largest slope of the sRGB decoding curve on [0, 1] (at 1): d/dV ((V + 0.055) / 1.055)^2.4.
SRGB_MAX_SLOPE = 2.4 / 1.055
EPS = 1e-9


@pytest.fixture
def rgba() -> np.ndarray:
    rng = np.random.default_rng(0)
    img = rng.random((6, 9, 4))
    img[0, 0] = [0.0, 0.0, 0.0, 0.0]
    img[0, 1] = [1.0, 1.0, 1.0, 1.0]
    img[0, 2] = [0.002, 0.0031308, 0.04, 0.5]  # around the linear segment of sRGB
    return img


def _oiio_write(path, data: np.ndarray, pixel_type: str, **attrs) -> None:
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(data.shape[1], data.shape[0], data.shape[2], pixel_type)
    for k, v in attrs.items():
        spec.attribute(k, v)
    assert out.open(str(path), spec), oiio.geterror()
    assert out.write_image(data), out.geterror()
    out.close()


def _oiio_read_raw(path, fmt: str) -> np.ndarray:
    cfg = oiio.ImageSpec()
    cfg.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), cfg)
    try:
        return inp.read_image(format=fmt)
    finally:
        inp.close()


def _leftovers(directory) -> list[str]:
    return sorted(n for n in os.listdir(directory) if ".tmp" in n)


# ----------------------------------------------------------------------------- sRGB

def test_srgb_decode_known_values():
    got = srgb_decode([0.0, 0.04045, 0.5, 1.0])
    # 0.21404114 is given to 8 decimals
    np.testing.assert_allclose(got, [0.0, 0.04045 / 12.92, 0.21404114, 1.0], rtol=0, atol=5e-9)
    # colour-science switches branches at 0.0031308 * 12.92 = 0.04044994 (IEC: 0.04045), so
    # 0.04045 itself takes the power branch, 2.3e-9 away from the linear one: the seam.
    assert got[1] == pytest.approx(0.04045 / 12.92, abs=5e-9)
    assert srgb_decode(0.04) == pytest.approx(0.04 / 12.92, rel=1e-12)


def test_srgb_encode_inverts_decode():
    x = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(srgb_encode(srgb_decode(x)), x, atol=1e-12)
    assert srgb_encode(0.0031308) == pytest.approx(0.0031308 * 12.92, rel=1e-6)


# ----------------------------------------------------------------------------- round trips

def test_exr_float_roundtrip(tmp_path, rgba):
    p = tmp_path / "a.exr"
    write_image(p, rgba * 10 - 1)  # HDR and negative values survive a float format
    d = read_image(p)
    assert (d.bits, d.is_float, d.encoding, d.quantization_step) == (32, True, "linear", None)
    assert d.has_alpha and d.channels == 4 and d.pixels.dtype == np.float64
    x = rgba * 10 - 1
    assert np.all(np.abs(d.pixels - x) <= np.abs(x) * np.finfo(np.float32).eps)


def test_exr_half_roundtrip(tmp_path, rgba):
    p = tmp_path / "h.exr"
    write_image(p, rgba, bits=16)
    d = read_image(p)
    assert (d.bits, d.is_float) == (16, True)
    # round to nearest half: relative 2^-11, and half the subnormal spacing 2^-24
    assert np.all(np.abs(d.pixels - rgba) <= np.abs(rgba) * 2.0**-11 + 2.0**-25)


def test_half_overflow_rejected(tmp_path, rgba):
    with pytest.raises(InputError, match="half"):
        write_image(tmp_path / "h.exr", rgba * 1e6, bits=16)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("ext,bits", [(".png", None), (".png", 16), (".tif", 8), (".tif", None)])
def test_integer_srgb_roundtrip(tmp_path, rgba, ext, bits):
    p = tmp_path / f"a{ext}"
    write_image(p, rgba, bits=bits)
    d = read_image(p)
    nbits = bits or (8 if ext == ".png" else 16)
    half_step = 0.5 / ((1 << nbits) - 1)
    assert (d.bits, d.is_float, d.encoding) == (nbits, False, "srgb")
    assert d.quantization_step == pytest.approx(2 * half_step)
    # In encoded units the error is at most half a code ...
    assert np.all(np.abs(srgb_encode(d.pixels[..., :3]) - srgb_encode(rgba[..., :3]))
                  <= half_step + EPS)
    # ... so in linear units at most the curve's slope times that; alpha is unencoded.
    assert np.all(np.abs(d.pixels[..., :3] - rgba[..., :3]) <= SRGB_MAX_SLOPE * half_step + EPS)
    assert np.all(np.abs(d.pixels[..., 3] - rgba[..., 3]) <= half_step + EPS)
    # each true value lies in its code's bin, whose linear width the image reports
    width = d.quantization_step_linear()
    assert np.all(np.abs(d.pixels - rgba) <= width + EPS)
    assert np.all(width[..., :3] <= SRGB_MAX_SLOPE * 2 * half_step + EPS)


def _srgb_decode_by_hand(v):
    """IEC 61966-2-1's decoding curve, written out."""
    v = np.asarray(v, float)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


@pytest.mark.parametrize("bits,encoding", [(8, "srgb"), (16, "srgb"), (8, "linear")])
def test_quantisation_width_is_one_code_by_hand(tmp_path, bits, encoding):
    """The linear width of one code (what a fit's quantisation σ = width/√12 comes from):
    sRGB code k spans dec((k − ½)/N) … dec((k + ½)/N), clipped to [0, 1], N = 2^bits − 1;
    linear codes and alpha span 1/N.  Read back from a PNG of known codes."""
    top = (1 << bits) - 1
    codes = np.array([0, 1, 2, 10, 11, 100, 200, top - 1, top], float)
    if bits == 16:
        codes[3:7] *= 257  # spread over the 16-bit range
    v = codes / top
    rgb = _srgb_decode_by_hand(v) if encoding == "srgb" else v
    img = np.stack([rgb, rgb[::-1], rgb, v], axis=-1)[None]  # (1, 9, 4), alpha = codes
    write_image(tmp_path / "q.png", img, bits=bits, encoding=encoding)
    d = read_image(tmp_path / "q.png")
    assert d.encoding == encoding
    if encoding == "srgb":  # the end codes' bins are clipped to [0, 1]
        lo, hi = np.maximum(codes - 0.5, 0) / top, np.minimum(codes + 0.5, top) / top
        width = _srgb_decode_by_hand(hi) - _srgb_decode_by_hand(lo)
    else:
        width = np.full(codes.shape, 1.0 / top)
    want = np.stack([width, width[::-1], width, np.full(codes.shape, 1.0 / top)], axis=-1)[None]
    np.testing.assert_allclose(d.quantization_step_linear(), want, rtol=1e-9, atol=0)
    # the function the fitter uses (phongfit.io.quantisation_width) is that one
    np.testing.assert_allclose(quantisation_width(d.pixels, 1.0 / top, encoding), want,
                               rtol=1e-9, atol=0)
    if encoding == "srgb":  # a value above white (a render's highlight) is in the top bin
        above = quantisation_width(np.array([[1.02, 1.1, 3.0, 1.0]]), 1.0 / top, encoding)
        np.testing.assert_allclose(above[0, :3], width[-1], rtol=1e-12)
    if encoding == "srgb" and bits == 8:
        # code 1 lies on the curve's linear segment: 1/255 divided by its slope 12.92
        assert d.quantization_step_linear()[0, 1, 0] == pytest.approx(1 / 255 / 12.92,
                                                                      rel=1e-12)


def test_integer_clipped(tmp_path):
    img = np.array([[[1.5, -0.2, 0.5, 2.0]]])
    write_image(tmp_path / "c.png", img)
    d = read_image(tmp_path / "c.png")
    assert d.pixels[0, 0, 0] == 1.0 and d.pixels[0, 0, 1] == 0.0 and d.pixels[0, 0, 3] == 1.0


def test_float_tiff_roundtrip(tmp_path, rgba):
    p = tmp_path / "f.tiff"
    write_image(p, rgba * 3, bits=32)
    d = read_image(p)
    assert (d.bits, d.is_float, d.encoding) == (32, True, "linear")
    np.testing.assert_allclose(d.pixels, rgba * 3, rtol=1.2e-7, atol=0)


def test_hdr_roundtrip(tmp_path, rgba):
    p = tmp_path / "a.hdr"
    x = rgba * 50
    x[1, 1, :3] = [-1.0, 0.5, 2.0]
    write_image(p, x)
    d = read_image(p)
    assert d.is_float and d.encoding == "linear" and not d.has_alpha
    assert np.all(d.pixels[..., 3] == 1.0)
    want = np.maximum(x[..., :3], 0)  # RGBE cannot store negatives
    # shared 8-bit mantissa: error below one mantissa step, max(rgb) / 128
    bound = want.max(axis=2, keepdims=True) / 128
    assert np.all(np.abs(d.pixels[..., :3] - want) <= bound)


def test_jpeg_roundtrip_constant(tmp_path):
    img = np.zeros((16, 16, 4))
    img[...] = [0.6, 0.1, 0.25, 0.3]
    p = tmp_path / "a.jpg"
    write_image(p, img)
    d = read_image(p)
    assert (d.bits, d.encoding, d.has_alpha, d.channels) == (8, "srgb", False, 3)
    assert np.all(d.pixels[..., 3] == 1.0)
    # lossy, but a flat colour survives to within ~1 code (chroma subsampling, rounding)
    err = np.abs(srgb_encode(d.pixels[..., :3]) - srgb_encode(img[..., :3]))
    assert err.max() <= 2 / 255


def test_linear_encoding_png_is_tagged(tmp_path, rgba):
    p = tmp_path / "lin.png"
    write_image(p, rgba, encoding="linear")
    raw = _oiio_read_raw(p, "uint8")
    np.testing.assert_array_equal(raw, np.rint(rgba * 255))
    d = read_image(p)  # the file declares itself linear
    assert d.encoding == "linear"
    assert np.all(np.abs(d.pixels - rgba) <= 0.5 / 255 + EPS)
    forced = read_image(p, encoding="srgb")
    np.testing.assert_allclose(forced.pixels[..., :3], srgb_decode(raw[..., :3] / 255))


def test_linear_encoding_tiff_needs_flag(tmp_path, rgba):
    p = tmp_path / "lin.tif"
    write_image(p, rgba, bits=16, encoding="linear")
    d = read_image(p, encoding="linear")
    assert d.encoding == "linear"
    assert np.all(np.abs(d.pixels - rgba) <= 0.5 / 65535 + EPS)


def test_alpha_is_not_encoded_and_straight(tmp_path):
    img = np.array([[[0.5, 0.2, 0.0, 0.25]]])
    p = tmp_path / "a.png"
    write_image(p, img)
    raw = _oiio_read_raw(p, "uint8")[0, 0]
    assert raw[3] == 64  # 0.25 * 255 = 63.75, unencoded
    # RGB stored sRGB-encoded and not premultiplied by alpha
    np.testing.assert_array_equal(raw[:3], np.rint(srgb_encode(img[0, 0, :3]) * 255))
    np.testing.assert_allclose(read_image(p).pixels[0, 0, 3], 64 / 255)


def test_grey_images_replicated(tmp_path):
    _oiio_write(tmp_path / "g.png", np.array([[[0], [255]]], np.uint8), "uint8")
    d = read_image(tmp_path / "g.png")
    assert d.channels == 1 and not d.has_alpha
    np.testing.assert_array_equal(d.pixels[0], [[0, 0, 0, 1], [1, 1, 1, 1]])
    _oiio_write(tmp_path / "ga.png", np.array([[[255, 51]]], np.uint8), "uint8",
                **{"oiio:UnassociatedAlpha": 1})
    d = read_image(tmp_path / "ga.png")
    assert d.has_alpha
    np.testing.assert_allclose(d.pixels[0, 0], [1, 1, 1, 0.2])


def test_exr_data_window_placed_in_display_window(tmp_path):
    p = tmp_path / "win.exr"
    out = oiio.ImageOutput.create(str(p))
    spec = oiio.ImageSpec(2, 1, 4, "float")
    spec.x, spec.y = 1, 2
    spec.full_x, spec.full_y, spec.full_width, spec.full_height = 0, 0, 4, 3
    assert out.open(str(p), spec)
    out.write_image(np.ones((1, 2, 4), np.float32))
    out.close()
    px = read_image(p).pixels
    assert px.shape == (3, 4, 4)
    assert px.sum() == 8 and np.all(px[2, 1:3] == 1)


def test_pixels_read_only(tmp_path, rgba):
    write_image(tmp_path / "a.exr", rgba)
    with pytest.raises(ValueError):
        read_image(tmp_path / "a.exr").pixels[0, 0, 0] = 1.0


def test_rgb_input_gets_alpha_one(tmp_path, rgba):
    write_image(tmp_path / "a.exr", rgba[..., :3])
    assert np.all(read_image(tmp_path / "a.exr").pixels[..., 3] == 1.0)


# ----------------------------------------------------------------------------- metadata

SCENE = {"image": {"width": 9, "height": 6}, "lights": [{"type": "point", "position": [1, 2, 3]}],
         "note": "quotes \" and unicode \u00e9"}


@pytest.mark.parametrize("ext", [".exr", ".png"])
def test_metadata_in_header(tmp_path, rgba, ext):
    p = tmp_path / f"m{ext}"
    write_image(p, rgba, metadata=SCENE)
    assert sorted(os.listdir(tmp_path)) == [p.name]  # no sidecar
    inp = oiio.ImageInput.open(str(p))
    assert json.loads(inp.spec().getattribute("phongfit:scene")) == SCENE
    inp.close()
    assert read_metadata(p) == SCENE
    assert read_image(p).metadata == SCENE


@pytest.mark.parametrize("ext", [".tif", ".hdr", ".jpg"])
def test_metadata_sidecar(tmp_path, rgba, ext):
    p = tmp_path / f"m{ext}"
    write_image(p, rgba, metadata=SCENE)
    sidecar = tmp_path / f"m{ext}.json"
    assert json.loads(sidecar.read_text()) == SCENE  # plain JSON: usable as a scene file
    assert read_metadata(p) == SCENE and read_image(p).metadata == SCENE
    write_image(p, rgba)  # rewritten without metadata: the stale sidecar goes
    assert not sidecar.exists()
    assert read_metadata(p) is None and read_image(p).metadata is None


def test_large_metadata_png(tmp_path, rgba):
    big = {"values": list(range(50000))}
    write_image(tmp_path / "b.png", rgba, metadata=big)
    assert read_metadata(tmp_path / "b.png") == big


def test_malformed_sidecar(tmp_path, rgba):
    write_image(tmp_path / "a.jpg", rgba)
    (tmp_path / "a.jpg.json").write_text("{not json")
    with pytest.raises(InputError, match="malformed metadata"):
        read_metadata(tmp_path / "a.jpg")


@pytest.mark.parametrize("text, match", [("[" * 100000 + "]" * 100000, "nested too deeply"),
                                         ('{"a": 1' + "0" * 5000 + "}", "digits")])
def test_deep_or_huge_header_metadata_is_malformed(tmp_path, rgba, text, match):
    """A phongfit:scene header nested 100000 deep: exit 1 (RecursionError) from
    ``phongfit fit x.exr`` before."""
    path = tmp_path / "deep.exr"
    spec = oiio.ImageSpec(rgba.shape[1], rgba.shape[0], 4, "float")
    spec.attribute("phongfit:scene", text)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(rgba.astype(np.float32))
    out.close()
    with pytest.raises(InputError, match=f"malformed metadata.*{match}"):
        read_metadata(path)


def test_metadata_must_be_json(tmp_path, rgba):
    with pytest.raises((TypeError, ValueError)):
        write_image(tmp_path / "a.exr", rgba, metadata={"x": float("nan")})
    assert os.listdir(tmp_path) == []


# ----------------------------------------------------------------------------- read errors

@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_nan_image_rejected(tmp_path, value):
    data = np.zeros((2, 2, 4), np.float32)
    data[1, 0, 2] = value
    _oiio_write(tmp_path / "n.exr", data, "float")
    with pytest.raises(InputError, match="image contains NaN or Inf pixels"):
        read_image(tmp_path / "n.exr")


def test_missing_and_corrupt_files(tmp_path, rgba):
    with pytest.raises(InputError, match="no such file"):
        read_image(tmp_path / "none.png")
    (tmp_path / "junk.png").write_bytes(b"not an image at all")
    with pytest.raises(InputError, match="cannot read image"):
        read_image(tmp_path / "junk.png")
    write_image(tmp_path / "big.exr", np.random.default_rng(1).random((64, 64, 4)))
    b = (tmp_path / "big.exr").read_bytes()
    (tmp_path / "trunc.exr").write_bytes(b[: len(b) // 2])
    with pytest.raises(InputError, match="trunc.exr: cannot read image"):
        read_image(tmp_path / "trunc.exr")
    with pytest.raises(InputError):
        read_metadata(tmp_path / "none.exr")


def test_truncated_png_error_is_one_line(tmp_path, rgba):
    """libpng prints its own complaint on stderr; the command's error stays one line."""
    import subprocess
    import sys

    write_image(tmp_path / "a.png", rgba)
    b = (tmp_path / "a.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(b[: len(b) // 2])
    proc = subprocess.run([sys.executable, "-m", "phongfit", "fit", str(tmp_path / "cut.png"),
                           "-o", str(tmp_path / "fit.json")], capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cut.png" in lines[0], proc.stderr
    assert not (tmp_path / "fit.json").exists()


def test_bad_read_encoding(tmp_path, rgba):
    write_image(tmp_path / "a.exr", rgba)
    with pytest.raises(InputError, match="encoding"):
        read_image(tmp_path / "a.exr", encoding="srgb")
    with pytest.raises(InputError, match="unknown encoding"):
        read_image(tmp_path / "a.exr", encoding="gamma")


# ----------------------------------------------------------------------------- write errors

@pytest.mark.parametrize("path", ["/proc/phongfit_x.png", "/nonexistent_dir_phongfit/x.png"])
def test_unwritable_path(path, rgba):
    with pytest.raises(InputError, match="cannot write image"):
        write_image(path, rgba, metadata=SCENE)
    assert not os.path.exists(path)


def test_missing_directory_leaves_nothing(tmp_path, rgba):
    with pytest.raises(InputError, match="no such directory"):
        write_image(tmp_path / "sub" / "x.jpg", rgba, metadata=SCENE)
    assert os.listdir(tmp_path) == []


def test_failed_rename_cleans_up(tmp_path, rgba):
    (tmp_path / "d.png").mkdir()  # the target is a directory: the rename fails
    (tmp_path / "e.tif").mkdir()
    with pytest.raises(InputError, match="d.png: cannot write image"):
        write_image(tmp_path / "d.png", rgba)
    with pytest.raises(InputError, match="e.tif: cannot write image"):
        write_image(tmp_path / "e.tif", rgba, metadata=SCENE)
    assert sorted(os.listdir(tmp_path)) == ["d.png", "e.tif"]


def test_ctrl_c_between_two_staged_files_leaves_no_temporary(tmp_path, monkeypatch):
    """`fit -o fit.json --mtl fit.mtl` interrupted after fit.json was staged: only an
    OSError removed the staged temporaries, so a KeyboardInterrupt (or any other error)
    left `.fit.tmpXXXX.json` beside the output."""
    from phongfit.io import files

    real = files._stage
    calls = []

    def stage(target, write):
        calls.append(target)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(target, write)

    monkeypatch.setattr(files, "_stage", stage)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_texts([(tmp_path / "fit.json", "{}"), (tmp_path / "fit.mtl", "x")])
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("name,kwargs,match", [
    ("a.bmp", {}, "unsupported image format"),
    ("a.png", {"bits": 32}, "supports bits"),
    ("a.jpg", {"bits": 16}, "supports bits"),
    ("a.exr", {"encoding": "srgb"}, "always linear"),
    ("a.png", {"encoding": "rec709"}, "unknown encoding"),
])
def test_bad_write_options(tmp_path, rgba, name, kwargs, match):
    with pytest.raises(InputError, match=match):
        write_image(tmp_path / name, rgba, **kwargs)
    assert os.listdir(tmp_path) == []


def test_bad_pixels_rejected(tmp_path, rgba):
    with pytest.raises(InputError, match="expected"):
        write_image(tmp_path / "a.exr", rgba[..., :2])
    bad = rgba.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        write_image(tmp_path / "a.png", bad)
    assert os.listdir(tmp_path) == []


def test_non_real_pixels_refused(tmp_path, rgba):
    """Complex pixels were cast to float64 (a ComplexWarning, the imaginary part dropped)
    and written; strings were parsed as numbers.  Now refused, naming ``rgba``, with no
    file left; bool pixels are documented as 0 and 1 and written so."""
    for bad in (rgba + 0.5j, rgba.astype(complex), rgba.astype(object),
                np.full(rgba.shape, "0.5"), [[[0.5] * 4, [0.5] * 3]]):
        with pytest.raises(InputError, match="a.exr: cannot write image: rgba "):
            write_image(tmp_path / "a.exr", bad)
    assert os.listdir(tmp_path) == []
    mask = np.zeros(rgba.shape, bool)
    mask[0, :, :] = True
    write_image(tmp_path / "m.png", mask)
    np.testing.assert_array_equal(read_image(tmp_path / "m.png").pixels, mask.astype(float))


def test_integer_codes_are_refused_not_written_white(tmp_path, rgba):
    """uint8 / uint16 pixels above 1 are an image's codes: taken as linear values, every
    code above 1 was clipped to white.  Refused with the decoding to do; 0/1 uint8 masks
    still write."""
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        codes = np.rint(rgba * top).astype(dtype)
        with pytest.raises(InputError, match=rf"{dtype.__name__} codes up to \d+.*\(codes / {top}"):
            write_image(tmp_path / "c.png", codes)
    assert os.listdir(tmp_path) == []
    write_image(tmp_path / "m.png", np.ones(rgba.shape, np.uint8))
    np.testing.assert_array_equal(read_image(tmp_path / "m.png").pixels, 1.0)


def test_overwrite_keeps_mode_and_follows_symlink(tmp_path, rgba):
    real = tmp_path / "real.exr"
    write_image(real, rgba)
    os.chmod(real, 0o640)
    link = tmp_path / "link.exr"
    link.symlink_to(real)
    write_image(link, rgba * 2)
    assert link.is_symlink()
    assert os.stat(real).st_mode & 0o777 == 0o640
    np.testing.assert_allclose(read_image(real).pixels, rgba * 2, rtol=1e-6)
    assert _leftovers(tmp_path) == []


# ----------------------------------------------------------------------------- text

def test_atomic_write_text(tmp_path):
    p = tmp_path / "fit.json"
    atomic_write_text(p, '{"a": 1}\n')
    atomic_write_text(p, "é\n")
    assert p.read_text(encoding="utf-8") == "é\n"
    assert os.stat(p).st_mode & 0o777 == 0o666 & ~_umask()
    assert _leftovers(tmp_path) == []
    with pytest.raises(InputError, match="cannot write file"):
        atomic_write_text(tmp_path / "nope" / "fit.json", "x")


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


# ----------------------------------------------------------------------------- MTL

MATERIAL = {
    "ambient": [0.24725, 0.1995, 0.0745, 1.0],
    "diffuse": [0.75164, 0.60648, 0.22648, 0.75],
    "specular": [0.628281, 0.555802, 0.366065, 1.0],
    "shininess": 51.2,
}


def test_mtl_roundtrip(tmp_path):
    p = tmp_path / "gold.mtl"
    write_mtl(p, MATERIAL, name="gold")
    got = read_mtl(p)
    assert got == {"name": "gold", **MATERIAL}
    assert read_mtl(p, name="gold") == got
    text = p.read_text()
    assert "newmtl gold" in text and "\nd 0.75\n" in text and "Ns 51.2" in text
    write_mtl(p, {**got, "shininess": np.float32(8)}, name=None)  # keeps the dict's name
    assert read_mtl(p) == {**got, "shininess": 8.0}


def test_mtl_partial_and_emission(tmp_path):
    p = tmp_path / "m.mtl"
    write_mtl(p, {"diffuse": [0.1, 0.2, 0.3], "emission": [0.5, 0, 0]})
    got = read_mtl(p)
    assert got == {"name": "phongfit", "diffuse": [0.1, 0.2, 0.3, 1.0], "emission": [0.5, 0, 0]}


def test_mtl_parsed_by_trimesh(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    write_mtl(tmp_path / "m.mtl", MATERIAL, name="gold")
    (tmp_path / "tri.obj").write_text(
        "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl gold\nf 1 2 3\n")
    mesh = trimesh.load(tmp_path / "tri.obj", force="mesh", process=False)
    mat = mesh.visual.material
    assert mat.name == "gold"
    np.testing.assert_allclose(mat.kwargs["kd"], MATERIAL["diffuse"][:3])
    np.testing.assert_allclose(mat.kwargs["ka"], MATERIAL["ambient"][:3])
    np.testing.assert_allclose(mat.kwargs["ks"], MATERIAL["specular"][:3])
    assert mat.glossiness == pytest.approx(51.2)
    np.testing.assert_array_equal(mat.diffuse[:3], np.rint(np.array(MATERIAL["diffuse"][:3]) * 255))


def test_mtl_foreign_file(tmp_path):
    p = tmp_path / "lib.mtl"
    p.write_text("# comment\nnewmtl first\nKd 0.5\nTr 0.25\nillum 2\nmap_Kd tex.png\n\n"
                 "newmtl second\nKa 0.1 0.2 0.3 # trailing comment\nd -halo 0.4\nNs 10\n")
    assert read_mtl(p) == {"name": "first", "diffuse": [0.5, 0.5, 0.5, 0.75]}
    assert read_mtl(p, "second") == {"name": "second", "ambient": [0.1, 0.2, 0.3, 1.0],
                                     "shininess": 10.0}
    with pytest.raises(InputError, match="no material named 'third'"):
        read_mtl(p, "third")


@pytest.mark.parametrize("text,match", [
    ("newmtl a\nKd 0.1 zero 0.3\n", r"m.mtl:2: Kd: expected a number"),
    ("newmtl a\nKs 0.1 0.2\n", r"m.mtl:2: Ks expects 3 numbers"),
    ("newmtl a\nNs\n", r"m.mtl:2: Ns expects one number"),
    ("Kd 1 1 1\n", r"m.mtl:1: Kd before any newmtl"),
    ("newmtl a\nd nan\n", r"m.mtl:2: d: expected a finite number"),
    ("# empty\n", "no materials"),
])
def test_mtl_malformed(tmp_path, text, match):
    (tmp_path / "m.mtl").write_text(text)
    with pytest.raises(InputError, match=match):
        read_mtl(tmp_path / "m.mtl")


def test_mtl_errors(tmp_path):
    with pytest.raises(InputError, match="cannot read MTL"):
        read_mtl(tmp_path / "none.mtl")
    with pytest.raises(InputError, match="one non-empty word"):
        write_mtl(tmp_path / "a.mtl", MATERIAL, name="two words")
    with pytest.raises(InputError, match="material.diffuse"):
        write_mtl(tmp_path / "a.mtl", {"diffuse": [1, 2]})
    with pytest.raises(InputError, match="material.specular"):
        write_mtl(tmp_path / "a.mtl", {"specular": 0.5})
    with pytest.raises(InputError, match=r"material.ambient\[1\]"):
        write_mtl(tmp_path / "a.mtl", {"ambient": [0.1, "x", 0.2]})
    with pytest.raises(InputError, match="unknown material field"):
        write_mtl(tmp_path / "a.mtl", {"diffuse": [1, 1, 1], "roughness": 0.5})
    with pytest.raises(InputError, match="cannot write file"):
        write_mtl(tmp_path / "no" / "a.mtl", MATERIAL)
    assert os.listdir(tmp_path) == []
