"""Images through Blender's image API: bit-exact round trips and every PNG flavour."""
import numpy as np
import pytest
from PIL import Image

from momo_prt.blender.images import ImageFileError, read_image, to_bytes, write_png


def test_write_read_round_trip_is_bit_exact(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.uniform(-0.2, 1.2, (17, 23, 4))
    path = tmp_path / "a.png"
    write_png(path, img)
    back = read_image(path)
    expected = to_bytes(img) / 255.0
    np.testing.assert_array_equal(back, expected)
    # the file holds exactly ⌊v·255⌋, row 0 at the top (checked with an independent reader)
    np.testing.assert_array_equal(np.asarray(Image.open(path).convert("RGBA")), to_bytes(img))
    # a second round trip changes nothing
    write_png(tmp_path / "b.png", back)
    np.testing.assert_array_equal(read_image(tmp_path / "b.png"), back)


def test_all_byte_values_survive(tmp_path):
    v = np.arange(256) / 255.0
    img = np.stack(np.broadcast_arrays(v[None, :], v[::-1][None, :], v[None, :] * 0 + 0.5, v[None, :]), -1)
    write_png(tmp_path / "ramp.png", img)
    np.testing.assert_array_equal(read_image(tmp_path / "ramp.png"), np.floor(img * 255) / 255)


@pytest.mark.parametrize("mode", ["L", "LA", "RGB", "RGBA", "P", "I;16"])
def test_png_flavours(tmp_path, mode):
    rng = np.random.default_rng(1)
    rgba = rng.integers(0, 256, (9, 12, 4), dtype=np.uint8)
    base = Image.fromarray(rgba, "RGBA")
    path = tmp_path / f"{mode.replace(';', '')}.png"
    if mode == "I;16":
        grey16 = rng.integers(0, 65536, (9, 12), dtype=np.uint16)
        Image.fromarray(grey16).save(path)
        got = read_image(path)
        np.testing.assert_allclose(got[..., 0], grey16 / 65535.0, atol=1e-12)
        np.testing.assert_array_equal(got[..., 3], 1.0)
        return
    im = base.convert(mode) if mode != "P" else base.convert("RGB").quantize(16)
    im.save(path)
    expected = np.asarray(im.convert("RGBA")) / 255.0
    np.testing.assert_array_equal(read_image(path), expected)


def test_jpeg_is_read(tmp_path):
    rgb = (np.random.default_rng(2).uniform(0, 1, (16, 16, 3)) * 255).astype(np.uint8)
    Image.fromarray(rgb).save(tmp_path / "a.jpg", quality=95)
    expected = np.asarray(Image.open(tmp_path / "a.jpg").convert("RGBA")) / 255.0
    np.testing.assert_allclose(read_image(tmp_path / "a.jpg"), expected, atol=3 / 255)


def test_bad_images(tmp_path):
    with pytest.raises(ImageFileError, match="not found"):
        read_image(tmp_path / "nope.png")
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(ImageFileError, match="bad.png"):
        read_image(tmp_path / "bad.png")
    with pytest.raises(ImageFileError, match="NaN"):
        write_png(tmp_path / "x.png", np.full((2, 2, 4), np.nan))


def test_a_jpeg_cut_short_with_an_end_marker_appended_is_refused(tmp_path, capfd):
    """Half a JPEG's data and then its end marker (FF D9) passes every header check; libjpeg then
    warns ("Corrupt JPEG data: premature end of data segment") and fills the rest grey. The read
    fails with one error naming the file instead, and the raw warning is not printed; the whole
    file reads silently."""
    rgb = (np.random.default_rng(3).uniform(0, 1, (64, 64, 3)) * 255).astype(np.uint8)
    Image.fromarray(rgb).save(tmp_path / "whole.jpg", quality=90)
    data = (tmp_path / "whole.jpg").read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[:len(data) // 2] + b"\xff\xd9")
    assert read_image(tmp_path / "whole.jpg").shape == (64, 64, 4)
    with pytest.raises(ImageFileError, match="cut.jpg: the JPEG's image data ends early"):
        read_image(tmp_path / "cut.jpg")
    out, err = capfd.readouterr()
    assert "Corrupt JPEG" not in out + err
