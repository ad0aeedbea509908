"""The unknown queue: crops the service could not place, answered by a tutor."""

from __future__ import annotations

import pytest

from conftest import LoreServer, eth80_files
from lore_client import Client, NotFoundError


@pytest.fixture(scope="module")
def client(server: LoreServer) -> Client:
    client = Client(server.url)
    for category in ("cup", "apple", "car"):
        client.learn(category, f"{category}1", eth80_files(category, f"{category}1")[::2])
    # Novelty thresholds come from the held-out calibration: let it catch up with the learning first.
    client.wait_calibrated()
    return client


def test_unknowns_are_queued_labelled_and_dismissed(client: Client) -> None:
    horse = eth80_files("horse", "horse1")[25]
    cow = eth80_files("cow", "cow1")[25]
    stats = client.stats()
    assert stats.unknowns_queued == 0
    answers = [client.classify(path) for path in (horse, cow)]
    assert all(a.unknown for a in answers), [(a.category, a.unknown_score) for a in answers]
    ids = [a.unknown_id for a in answers]
    assert all(i is not None for i in ids)
    horse_id, cow_id = int(ids[0] or 0), int(ids[1] or 0)

    # The same crop again is one entry seen twice.
    again = client.classify(horse)
    assert again.unknown_id == horse_id
    assert client.unknown(horse_id).seen == 2

    page = client.unknowns(limit=1)
    assert page.total == 2 and len(page.unknowns) == 1
    assert page.next_cursor is not None
    listed = {u.id for u in client.iter_unknowns(page_size=1)}
    assert listed == {horse_id, cow_id}
    entry = client.unknown(cow_id)
    assert entry.source.get("kind") == "classify"
    assert entry.prediction.category in {"cup", "apple", "car"}
    assert client.stats().unknowns_queued == 2

    crop = client.unknown_crop(horse_id)
    assert crop.startswith(b"\x89PNG\r\n\x1a\n") and len(crop) > 1000

    labelled = client.label_unknown(horse_id, "horse", "horse1")
    assert labelled.id == horse_id and labelled.label.category == "horse"
    assert labelled.learned.new_class
    assert "horse" in {c.category for c in client.classes()}
    assert client.classify(horse).category == "horse"
    with pytest.raises(NotFoundError) as twice:
        client.label_unknown(horse_id, "horse", "horse1")
    assert (twice.value.status, twice.value.code) == (404, "unknown_not_found")

    dismissed = client.dismiss_unknown(cow_id)
    assert dismissed.id == cow_id
    with pytest.raises(NotFoundError):
        client.unknown(cow_id)
    assert "cow" not in {c.category for c in client.classes()}

    after = client.stats()
    assert after.unknowns_queued == 0
    accuracy = after.raw["accuracy"]
    assert (accuracy["unknowns_labelled"], accuracy["unknowns_dismissed"]) == (1, 1)
    assert after.corrections == stats.corrections + 1


def test_an_unsure_observation_queues_its_most_informative_view(client: Client) -> None:
    dog = eth80_files("dog", "dog1")
    opened = client.open_observation()
    for path in (dog[25], dog[30]):
        client.add_observation_view(opened.id, path)
    closed = client.close_observation(opened.id)
    if closed.done and not closed.unknown:
        pytest.fail(f"two dog views fused to a confident {closed.category}")
    assert closed.unknown_id is not None
    entry = client.unknown(closed.unknown_id)
    assert entry.source.get("kind") == "observation"
    assert entry.source.get("session") == opened.id
