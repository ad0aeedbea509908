"""Whole frames: Washington RGB-D crops pasted into one camera frame, classified by box in one request."""

from __future__ import annotations

from typing import List, Tuple

import pytest

from conftest import LoreServer, washington_views
from lore_client import Client, FrameBox, InvalidInputError, RawImage
from pngio import blank, paste, read_png

OBJECTS = ("apple_1", "banana_1", "bowl_1")
FRAME_W, FRAME_H = 480, 240


@pytest.fixture(scope="module")
def client(server: LoreServer) -> Client:
    client = Client(server.url)
    if "/v1/frames" not in client.openapi()["paths"]:
        pytest.skip(f"this lore binary ({server.url}) has no POST /v1/frames yet")
    for obj in OBJECTS:
        client.learn(f"wa-{obj[:-2]}", obj, washington_views(obj, 1, every=4))
    # Confidences are compared across calls: the held-out calibration must have caught up with the learning.
    client.wait_calibrated()
    return client


def _frame() -> Tuple[RawImage, RawImage, List[Tuple[RawImage, RawImage, FrameBox]]]:
    """A grey RGB frame and a depth frame (0 = missing) with one unseen crop of each object side by side."""
    rgb = blank(FRAME_W, FRAME_H, 3, fill=120)
    depth = blank(FRAME_W, FRAME_H, 2)
    placed: List[Tuple[RawImage, RawImage, FrameBox]] = []
    x = 10
    for obj in OBJECTS:
        # Not one of the views learned (every fourth); banana has the first camera height only.
        view = washington_views(obj, 1)[2]
        assert view.depth is not None
        crop, crop_depth = read_png(str(view.rgb)), read_png(str(view.depth))
        y = 20 + 10 * len(placed)
        assert x + crop.width <= FRAME_W and y + crop.height <= FRAME_H
        paste(rgb, FRAME_W, 3, crop, x, y)
        paste(depth, FRAME_W, 2, crop_depth, x, y)
        placed.append((crop, crop_depth, FrameBox(x, y, crop.width, crop.height, id=obj)))
        x += crop.width + 15
    return RawImage(FRAME_W, FRAME_H, 3, bytes(rgb)), RawImage(FRAME_W, FRAME_H, 1, bytes(depth)), placed


def test_frame_answers_equal_per_crop_answers(client: Client) -> None:
    rgb, depth, placed = _frame()
    # Boxes in an order other than left to right: answers must follow box order.
    boxes = [placed[2][2], placed[0][2], placed[1][2]]
    result = client.classify_frame(rgb, depth, boxes=boxes, top_k=2, frame_id="f-1")
    assert result.frame_id == "f-1"
    assert [o.id for o in result.objects] == [b.id for b in boxes]
    by_id = {box.id: (crop, crop_depth) for crop, crop_depth, box in placed}
    right = 0
    for obj, box in zip(result.objects, boxes):
        assert (obj.region.x, obj.region.y, obj.region.width, obj.region.height) == (
            box.x, box.y, box.width, box.height,
        )
        crop, crop_depth = by_id[box.id]
        alone = client.classify(crop, crop_depth, top_k=2)
        assert (obj.answer.category, obj.answer.instance) == (alone.category, alone.instance)
        assert obj.answer.confidence == pytest.approx(alone.confidence, abs=1e-4)
        # Novelty verdicts are left out: a novel object joins the unknown queue, which makes the server refit
        # its held-out thresholds, so the same crop's novelty score may move between two calls.
        assert [c.category for c in obj.answer.top_k] == [c.category for c in alone.top_k]
        right += obj.answer.category == f"wa-{(box.id or '')[:-2]}"
    assert right >= 2, [(o.id, o.answer.category) for o in result.objects]


def test_frame_boxes_as_tuples(client: Client) -> None:
    rgb, depth, placed = _frame()
    box = placed[0][2]
    result = client.classify_frame(rgb, depth, boxes=[(box.x, box.y, box.width, box.height)])
    assert len(result.objects) == 1 and result.objects[0].region.x == box.x


def test_frame_refusals_carry_their_codes(client: Client) -> None:
    rgb, depth, _ = _frame()
    with pytest.raises(InvalidInputError) as outside:
        client.classify_frame(rgb, depth, boxes=[(FRAME_W - 10, 0, 50, 50)])
    assert outside.value.code == "box_outside_frame"
    with pytest.raises(InvalidInputError) as none:
        client.classify_frame(rgb, depth, boxes=[])
    assert none.value.code == "no_objects"
    small_depth = RawImage(10, 10, 1, bytes(200))
    with pytest.raises(InvalidInputError) as sizes:
        client.classify_frame(rgb, small_depth, boxes=[(0, 0, 50, 50)])
    assert sizes.value.code == "frame_size_mismatch"


def test_label_image_cuts_one_object_per_label(client: Client) -> None:
    rgb, depth, placed = _frame()
    labels = blank(FRAME_W, FRAME_H, 1)
    # Label values out of placement order: the answers come in ascending label order.
    values = (3, 1, 2)
    for value, (crop, _, box) in zip(values, placed):
        fill = RawImage(crop.width, crop.height, 1, bytes([value]) * (crop.width * crop.height))
        paste(labels, FRAME_W, 1, fill, box.x, box.y)
    result = client.classify_frame(rgb, depth, labels=RawImage(FRAME_W, FRAME_H, 1, bytes(labels)))
    assert [o.label for o in result.objects] == [1, 2, 3]
    for obj in result.objects:
        crop, crop_depth, box = placed[values.index(obj.label or 0)]
        assert (obj.region.x, obj.region.y, obj.region.width, obj.region.height) == (
            box.x, box.y, box.width, box.height,
        )
        full = RawImage(crop.width, crop.height, 1, b"\xff" * (crop.width * crop.height))
        alone = client.classify(crop, crop_depth, full)
        assert (obj.answer.category, obj.answer.instance) == (alone.category, alone.instance)
        assert obj.answer.confidence == pytest.approx(alone.confidence, abs=1e-4)
