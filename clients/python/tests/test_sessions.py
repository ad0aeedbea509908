"""Teaching and observation sessions through `teach` and `observe`, on ETH-80 views with viewpoints."""

from __future__ import annotations

import random
from typing import Iterator, List, Optional

import pytest

from conftest import LoreServer, eth80_files, eth80_views
from lore_client import Client, NotFoundError, View, Viewpoint, nearest


@pytest.fixture(scope="module")
def client(server: LoreServer) -> Client:
    """Four ETH-80 categories, one instance each, from every second view."""
    client = Client(server.url)
    for category in ("cup", "apple", "car", "pear"):
        client.learn(category, f"{category}1", eth80_files(category, f"{category}1")[::2])
    # Novelty thresholds come from the held-out calibration: let it catch up with the learning first.
    client.wait_calibrated()
    return client


def test_teach_stops_before_the_views_run_out_and_keeps_only_trained_views(client: Client) -> None:
    views = eth80_views("cup", "cup3")
    random.Random(7).shuffle(views)
    pulled: List[View] = []

    def arriving() -> Iterator[View]:
        for view in views:
            pulled.append(view)
            yield view

    result = client.teach(("cup", "cup3"), arriving())

    assert result.offered < len(views), "the session never plateaued on 41 views"
    # `teach` stopped reading the robot's views as soon as the server said so.
    assert len(pulled) == result.offered
    assert not result.status.capture_more
    assert result.status.state == "plateaued" and result.status.stop == "plateau"
    assert result.status.captured == result.offered
    assert len(result.status.curve) == result.offered
    committed = result.committed
    assert committed.label.category == "cup" and committed.label.instance == "cup3"
    assert committed.captured == result.offered
    # Commit kept exactly the views the session trained on, and reported the rest discarded.
    assert committed.stored == result.status.selected
    assert 0 < committed.stored < committed.captured
    assert committed.discarded == committed.captured - committed.stored
    assert len(committed.view_ids) == committed.stored
    kept = client.views("cup", "cup3")
    assert sorted(v.id for v in kept) == sorted(committed.view_ids)
    # The session is gone once committed.
    with pytest.raises(NotFoundError):
        client.teach_status(committed.id)
    # The views it never offered are new to the network: they land in the category, and the taught
    # instance is now live for classification.
    unseen = views[result.offered :][::2]
    answers = [client.classify(v.rgb) for v in unseen]
    assert sum(a.category == "cup" for a in answers) >= 0.8 * len(answers)
    assert any(a.instance == "cup3" for a in answers)


def test_teach_by_hand_and_abort_leaves_nothing(client: Client) -> None:
    views = eth80_views("cow", "cow1")
    opened = client.open_teach(("cow", "cow1"), policy={"patience": 3})
    assert opened.state == "capturing" and opened.capture_more
    status = client.offer_view(opened.id, views[0])
    assert status.captured == 1
    status = client.offer_views(opened.id, views[1:3])
    assert status.captured == 3
    assert client.teach_status(opened.id).captured == 3
    assert any(s.id == opened.id for s in client.teach_sessions())
    aborted = client.abort_teach(opened.id)
    assert aborted.state == "aborted"
    assert "cow" not in {c.category for c in client.classes()}
    with pytest.raises(NotFoundError) as missing:
        client.commit_teach(opened.id)
    assert missing.value.code == "not_found"


def test_observe_follows_next_view_until_done(client: Client) -> None:
    views = eth80_views("apple", "apple2")
    points = [v.viewpoint for v in views]
    assert all(p is not None for p in points)
    candidates: List[Viewpoint] = [p for p in points if p is not None]
    asked: List[Viewpoint] = []
    given: List[Viewpoint] = []

    def view_for(suggested: Viewpoint) -> Optional[View]:
        asked.append(suggested)
        chosen = views[nearest(suggested, candidates)]
        assert chosen.viewpoint is not None
        given.append(chosen.viewpoint)
        return chosen

    first = views[0]  # the top view, the least informative one
    result = client.observe(first, view_for)

    steps = result.steps
    assert steps[-1].done, [(s.views, s.category, s.confidence) for s in steps]
    assert steps[-1].stop_reason is not None
    assert result.closed.category == "apple"
    assert result.closed.views == len(steps)
    assert [s.views for s in steps] == list(range(1, len(steps) + 1))
    # Every step but the last suggested where to look, and `observe` went there.
    assert len(asked) == len(steps) - 1
    for step, suggestion in zip(steps, asked):
        assert step.next_view == suggestion
    assert result.viewpoints[1:] == given
    for suggestion, went in zip(asked, given):
        assert suggestion.angle_to(went) < 15.0
    # The advice never sends the camera back where it has been.
    visited = [first.viewpoint] + given
    assert len({(v.azimuth_deg, v.elevation_deg) for v in visited if v is not None}) == len(visited)
    with pytest.raises(NotFoundError):
        client.observation(result.id)


def test_observation_by_hand(client: Client) -> None:
    views = eth80_views("car", "car2")
    opened = client.open_observation({"max_views": 2, "confidence_threshold": 0.999999, "entropy_threshold": 1e-9})
    first = client.add_observation_view(opened.id, views[30])
    assert first.views == 1 and first.id == opened.id
    assert first.next_view is not None
    assert client.observation(opened.id).views == 1
    second = client.add_observation_view(opened.id, views[10])
    assert second.views == 2 and second.done and second.stop_reason == "max_views"
    closed = client.close_observation(opened.id)
    assert closed.views == 2
