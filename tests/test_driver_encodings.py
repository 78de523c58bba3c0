"""Encodings camera drivers publish, decoded to RGB and checked against hand-made inputs.

Each input is built here from its definition, not with the library that decodes it: a Bayer
mosaic keeps one colour per pixel where the pattern puts it, packed 4:2:2 YUV is written from
the BT.601 (studio range) equations of V4L2's YUYV and UYVY; a JPEG and a PNG come from
OpenCV's encoder.
"""

import numpy as np
import pytest
from sensor_msgs.msg import CompressedImage, Image

from occ_msgs_py import conversions as conv


def smooth_rgb(h=24, w=32):
    """An image whose colour changes slowly (demosaicing and chroma subsampling are exact on
    flat colour and nearly so on a gentle ramp)."""
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([40 + 4 * x, 200 - 3 * y, 90 + 2 * x + y], axis=2).clip(0, 255).astype(
        np.uint8)


#: where R, G, B sit in the 2x2 cell of each ROS Bayer pattern (row-major: [0,0], [0,1], ...)
PATTERNS = {'bayer_rggb8': 'RGGB', 'bayer_bggr8': 'BGGR', 'bayer_gbrg8': 'GBRG',
            'bayer_grbg8': 'GRBG'}


@pytest.mark.parametrize('encoding', sorted(PATTERNS))
def test_bayer_mosaics_are_demosaiced_to_the_right_colours(encoding):
    rgb = smooth_rgb()
    mosaic = np.empty(rgb.shape[:2], np.uint8)
    for k, colour in enumerate(PATTERNS[encoding]):
        r, c = divmod(k, 2)
        mosaic[r::2, c::2] = rgb[r::2, c::2, 'RGB'.index(colour)]
    out = conv.image_to_rgb(conv.numpy_to_image(mosaic, encoding))
    inner = (slice(2, -2), slice(2, -2))
    err = np.abs(out[inner].astype(int) - rgb[inner].astype(int))
    # bilinear demosaicing of a ramp of at most 4 levels a pixel: a few levels off; a wrong
    # pattern swaps red and blue (~100 levels here)
    assert err.max() <= 8, (encoding, err.max())


def yuv_of(rgb):
    """BT.601 YCbCr, studio range (Y 16-235, Cb/Cr 16-240), as V4L2 cameras send YUYV/UYVY."""
    r, g, b = (rgb[..., k].astype(float) for k in range(3))
    y = 16 + (65.481 * r + 128.553 * g + 24.966 * b) / 255
    u = 128 + (-37.797 * r - 74.203 * g + 112.0 * b) / 255
    v = 128 + (112.0 * r - 93.786 * g - 18.214 * b) / 255
    return y, u, v


@pytest.mark.parametrize('encoding', ['yuv422', 'uyvy', 'yuv422_yuy2', 'yuyv'])
def test_packed_yuv422_is_converted(encoding):
    rgb = smooth_rgb()
    y, u, v = yuv_of(rgb)
    u2 = (u[:, 0::2] + u[:, 1::2]) / 2          # one U, V per pixel pair
    v2 = (v[:, 0::2] + v[:, 1::2]) / 2
    packed = np.empty(rgb.shape[:2] + (2,), np.uint8)
    chroma = np.empty(rgb.shape[:2], float)
    chroma[:, 0::2], chroma[:, 1::2] = u2, v2
    if encoding in ('yuv422', 'uyvy'):           # U0 Y0 V0 Y1
        packed[..., 0], packed[..., 1] = chroma.round(), y.round()
    else:                                        # Y0 U0 Y1 V0
        packed[..., 0], packed[..., 1] = y.round(), chroma.round()
    out = conv.image_to_rgb(conv.numpy_to_image(packed, encoding))
    err = np.abs(out.astype(int) - rgb.astype(int))
    # 8-bit rounding and the averaged chroma of a pixel pair: a few levels; a swapped Y/UV
    # layout or U/V order is off by tens
    assert err.max() <= 8 and err.mean() < 2.5, (encoding, err.max(), err.mean())


def test_odd_width_yuv_is_refused():
    with pytest.raises(ValueError, match='even width'):
        conv.image_to_rgb(conv.numpy_to_image(np.zeros((4, 5, 2), np.uint8), 'yuv422'))


@pytest.mark.parametrize('ext,fmt,tol', [('.png', 'png', 0), ('.jpg', 'jpeg', 12)])
def test_compressed_images_decode(ext, fmt, tol):
    import cv2

    rgb = smooth_rgb()
    ok, buf = cv2.imencode(ext, rgb[..., ::-1])
    assert ok
    msg = CompressedImage(format=f'rgb8; {fmt} compressed bgr8', data=buf.tobytes())
    out = conv.message_to_rgb(msg)
    assert out.shape == rgb.shape
    assert np.abs(out.astype(int) - rgb.astype(int)).max() <= tol


def test_bad_compressed_images_are_clear_errors():
    with pytest.raises(ValueError, match='does not decode'):
        conv.compressed_to_rgb(CompressedImage(format='jpeg', data=b'\xff\xd8 not a jpeg'))
    with pytest.raises(ValueError, match='not jpeg or png'):
        conv.compressed_to_rgb(CompressedImage(format='theora', data=b'x'))
    with pytest.raises(ValueError, match='accepted'):
        conv.image_to_rgb(conv.numpy_to_image(np.zeros((2, 2), np.uint16), 'mono16'))


@pytest.mark.parametrize('encoding', ['yuv422', 'uyvy', 'yuv422_yuy2', 'yuyv', *sorted(PATTERNS)])
@pytest.mark.parametrize('h, w', [(0, 4), (2, 0)])
def test_empty_driver_images_are_empty_rgb(encoding, h, w):
    """An empty packed-YUV or Bayer image (no rows or no columns) is an empty (H, W, 3) RGB
    image, not an OpenCV error."""
    ch = 2 if encoding in ('yuv422', 'uyvy', 'yuv422_yuy2', 'yuyv') else 1
    msg = Image(height=h, width=w, encoding=encoding, step=w * ch)
    out = conv.image_to_rgb(msg)
    assert out.shape == (h, w, 3) and out.dtype == np.uint8


@pytest.mark.parametrize('encoding', ['yuv422', 'uyvy', 'yuv422_yuy2', 'yuyv'])
def test_odd_width_yuv_error_says_the_width(encoding):
    """The error for an odd-width packed YUV image names the encoding and the width."""
    with pytest.raises(ValueError, match=rf'^{encoding} images need an even width, got 5$'):
        conv.image_to_rgb(conv.numpy_to_image(np.zeros((4, 5, 2), np.uint8), encoding))


def test_undecodable_compressed_images_say_their_format_and_size():
    """compressed_to_rgb refuses empty data with its ValueError (OpenCV's imdecode would assert),
    and its message names the format (or 'no format') and the number of bytes."""
    with pytest.raises(ValueError, match=r'^compressed image \(jpeg, 0 bytes\) does not decode$'):
        conv.compressed_to_rgb(CompressedImage(format='jpeg', data=b''))
    with pytest.raises(ValueError, match=r'^compressed image \(no format, 0 bytes\) does not'):
        conv.compressed_to_rgb(CompressedImage(format='', data=b''))
    with pytest.raises(ValueError, match=r'^compressed image \(png, 9 bytes\) does not decode$'):
        conv.compressed_to_rgb(CompressedImage(format='png', data=b'not a png'))
    with pytest.raises(ValueError, match=r'^compressed image \(no format, 9 bytes\) does not'):
        conv.compressed_to_rgb(CompressedImage(format='', data=b'not a png'))
