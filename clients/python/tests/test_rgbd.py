"""RGB-D crops of the Washington RGB-D Object Dataset: depth and masks, raw pixels, every image form."""

from __future__ import annotations

import pytest

from conftest import LoreServer, washington_views
from lore_client import Client, InvalidInputError, RawImage
from pngio import read_png


@pytest.fixture(scope="module")
def client(server: LoreServer) -> Client:
    """apple_1, banana_1 and bowl_1 learned from every third crop of the lowest camera height."""
    client = Client(server.url)
    for obj in ("apple_1", "banana_1", "bowl_1"):
        views = washington_views(obj, 1, every=3)
        assert views and all(v.depth is not None for v in views)
        results = client.learn(f"wa-{obj[:-2]}", obj, views)
        assert len(results) == len(views)
    # Confidences are compared across calls: the held-out calibration must have caught up with the learning.
    client.wait_calibrated()
    return client


def test_washington_rgbd_crops_with_depth_and_mask(client: Client) -> None:
    right = total = 0
    for obj in ("apple_1", "bowl_1"):
        # Sequence 2 is another camera height: views the network never saw.
        for view in washington_views(obj, 2, every=8):
            answer = client.classify(view.rgb, view.depth, view.mask)
            assert answer.compared_on == "rgb_depth"
            total += 1
            right += answer.category == f"wa-{obj[:-2]}"
    assert right >= 0.8 * total, (right, total)


def test_raw_pixels_answer_as_the_png_files(client: Client) -> None:
    view = washington_views("banana_1", 1)[5]
    assert view.depth is not None
    from_files = client.classify(view.rgb, view.depth)
    rgb, depth = read_png(str(view.rgb)), read_png(str(view.depth))
    assert (rgb.channels, depth.channels) == (3, 1)
    from_raw = client.classify(rgb, depth)
    from_tuple = client.classify((rgb.width, rgb.height, 3, rgb.data), (depth.width, depth.height, 1, depth.data))
    from_bytes = client.classify(open(str(view.rgb), "rb").read(), open(str(view.depth), "rb").read())
    for other in (from_raw, from_tuple, from_bytes):
        assert (other.category, other.instance) == (from_files.category, from_files.instance)
        assert other.confidence == pytest.approx(from_files.confidence, abs=1e-6)
        # Not the novelty scores: queueing a novel crop makes the server refit its held-out thresholds, so
        # the same crop's unknown_score may move between two calls.
        assert [c.category for c in other.top_k] == [c.category for c in from_files.top_k]
    # A raw image whose data is a byte short is refused, not guessed at.
    with pytest.raises(InvalidInputError) as refused:
        client.classify(RawImage(rgb.width, rgb.height, 3, rgb.data[:-1]))
    assert (refused.value.status, refused.value.code) == (400, "invalid_image")
