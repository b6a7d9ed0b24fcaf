"""RLE strings: checking, and the pixel-index form the tracker works on."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pycocotools import mask as mask_utils

from motsfusion_jax.host.rle import RleError, check_rle, decode_rle, encode_mask, mask_area, pixels_to_rle, rle_box, rle_counts, rle_object, rle_pixels


@given(st.integers(1, 30), st.integers(1, 30), st.data())
def test_pixel_indices_round_trip_with_pycocotools(h, w, data):
    mask = data.draw(arrays(bool, (h, w)))
    counts = encode_mask(mask)
    pixels = rle_pixels(counts)
    np.testing.assert_array_equal(pixels, np.flatnonzero(mask.ravel(order="F")))
    assert pixels_to_rle(pixels, h, w) == counts
    np.testing.assert_array_equal(decode_rle(counts, h, w), mask)
    check_rle(counts, h, w)
    assert sum(rle_counts(counts)) == h * w and mask_utils.area(rle_object(counts, h, w)) == mask_area(counts) == mask.sum()


def test_box_and_errors():
    mask = np.zeros((10, 20), bool)
    mask[2:5, 3:9] = True
    assert rle_box(encode_mask(mask), 10, 20) == (3.0, 2.0, 9.0, 5.0)
    with pytest.raises(RleError, match="covers|cover"):
        check_rle(encode_mask(mask), 10, 21)
    with pytest.raises(RleError, match="ends inside a number"):
        rle_counts("0o")


def test_pixels_are_kept_read_only():
    m = np.zeros((7, 5), bool)
    m[2:5, 1:3] = True
    counts = encode_mask(m)
    pixels = rle_pixels(counts)
    assert rle_pixels(counts) is pixels  # kept: the stages read a mask several times
    with pytest.raises(ValueError):
        pixels[0] = 0  # a caller cannot change what the next caller reads
    np.testing.assert_array_equal(pixels, np.flatnonzero(m.ravel(order="F")))
    assert not rle_pixels(encode_mask(np.zeros((7, 5), bool))).flags.writeable
