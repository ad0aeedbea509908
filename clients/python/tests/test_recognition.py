"""Classify, learn, correct and forget against a real server, on ETH-80 and Washington RGB-D crops."""

from __future__ import annotations

from collections import Counter

import pytest

from conftest import LoreServer, eth80_files
from lore_client import Client, View

CATEGORIES = ("cup", "apple", "car")


@pytest.fixture(scope="module")
def taught(server: LoreServer) -> Client:
    """cup1, apple1 and car1 learned from every second view."""
    client = Client(server.url)
    for category in CATEGORIES:
        results = client.learn(category, f"{category}1", eth80_files(category, f"{category}1")[::2])
        assert len(results) == 21
        assert results[0].new_class
        assert all(r.view_id is not None for r in results)
    # Novelty thresholds come from the held-out calibration: let it catch up with the learning first.
    client.wait_calibrated()
    return client


def test_health_ready_and_identity(server: LoreServer) -> None:
    with Client(server.url) as client:
        assert client.health().status == "ok"
        assert client.ready().status == "ready"
        me = client.whoami()
        assert (me.actor, me.authenticated) == ("anonymous", False)
        assert "classify" in me.may
        assert "/v1/classify" in client.openapi()["paths"]


def test_classify_unseen_instances_of_learned_categories(taught: Client) -> None:
    answers: Counter[bool] = Counter()
    for category in CATEGORIES:
        for path in eth80_files(category, f"{category}2")[::8]:
            answer = taught.classify(path, top_k=3)
            assert answer.category == answer.top_k[0].category
            assert len(answer.top_k) == 3
            assert 0.0 <= answer.confidence <= 1.0
            assert answer.compared_on == "rgb"
            answers[answer.category == category] += 1
    # Leave-one-instance-out on three distinct categories: nearly every view lands in its category.
    assert answers[True] >= 0.8 * sum(answers.values()), answers


def test_stats_count_what_was_done(taught: Client) -> None:
    before = taught.stats()
    assert before.classes >= 2 and before.nodes > 0 and before.bytes_on_disk > 0
    assert before.stored_views == sum(len(taught.views(c.category)) for c in taught.classes())
    taught.classify(eth80_files("apple", "apple3")[3])
    taught.classify(eth80_files("apple", "apple3")[5])
    after = taught.stats()
    assert after.classifications == before.classifications + 2
    assert after.stored_views == before.stored_views
    assert after.model_id.startswith("efficientnet-lite0")


def test_learned_view_is_recognised_as_its_instance(taught: Client) -> None:
    answer = taught.classify(eth80_files("car", "car1")[0])
    assert (answer.category, answer.instance) == ("car", "car1")
    assert answer.instance_confidence > 0.5


def test_correct_teaches_the_instance(taught: Client) -> None:
    view = eth80_files("cup", "cup2")[20]
    before = taught.classify(view)
    assert before.instance != "cup2"
    stats_before = taught.stats()
    learned = taught.correct(view, "cup", "cup2", predicted=(before.category, before.instance))
    assert learned.view_id is not None
    after = taught.classify(view)
    assert (after.category, after.instance) == ("cup", "cup2")
    assert taught.stats().corrections == stats_before.corrections + 1
    assert any(v.id == learned.view_id for v in taught.views("cup", "cup2"))


def test_forget_instance_then_category(taught: Client) -> None:
    taught.learn("car", "car2", eth80_files("car", "car2")[:6])
    forgot = taught.forget("car", "car2")
    assert forgot.views_removed == 6
    cars = [c for c in taught.classes() if c.category == "car"]
    assert [i.instance for i in cars[0].instances] == ["car1"]
    forgot = taught.forget("car")
    assert forgot.nodes_removed > 0 and forgot.views_removed == 21
    assert "car" not in {c.category for c in taught.classes()}
    answer = taught.classify(eth80_files("car", "car1")[0])
    assert answer.category != "car"
    # The knowledge base stays usable for what remains.
    for category in ("cup", "apple"):
        assert taught.classify(eth80_files(category, f"{category}1")[0]).category == category


def test_view_objects_are_accepted_everywhere(server: LoreServer) -> None:
    client = Client(server.url)
    views = [View(p) for p in eth80_files("pear", "pear1")[:3]]
    assert len(client.learn("pear", "pear1", views)) == 3
    assert client.classify(views[0].rgb).category == "pear"
