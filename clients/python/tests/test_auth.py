"""API keys made with `lore keys new`, one per role, and what each role may do."""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path
from typing import Dict, Iterator, Tuple

import pytest

from conftest import LORE_BIN, LoreServer, eth80_files
from lore_client import AuthError, Client, ForbiddenError, UnauthenticatedError

ROLES = ("robot", "tutor", "operator")


def new_key(name: str, role: str) -> Tuple[str, str]:
    """The key `lore keys new` prints on its first line, and the keys-file entry after it."""
    out = subprocess.run(
        [str(LORE_BIN), "keys", "new", "--name", name, "--role", role],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    key, _, entry = out.partition("\n")
    assert key.strip() and "sha256" in entry
    return key.strip(), entry


@pytest.fixture(scope="module")
def keyed() -> Iterator[Tuple[LoreServer, Dict[str, str]]]:
    if not LORE_BIN.is_file():
        pytest.skip(f"no lore binary at {LORE_BIN}")
    keys: Dict[str, str] = {}
    entries = []
    for role in ROLES:
        key, entry = new_key(f"py-{role}", role)
        keys[role] = key
        entries.append(entry)
    folder = Path(tempfile.mkdtemp(prefix="lore-py-keys-"))
    keys_file = folder / "keys.toml"
    keys_file.write_text("\n".join(entries))
    lore = LoreServer(["--api-keys", str(keys_file)])
    yield lore, keys
    lore.stop()


def test_each_key_is_its_role(keyed: Tuple[LoreServer, Dict[str, str]]) -> None:
    lore, keys = keyed
    for role in ROLES:
        with Client(lore.url, keys[role]) as client:
            me = client.whoami()
            assert (me.actor, me.role, me.authenticated) == (f"py-{role}", role, True)


def test_missing_or_wrong_key_is_unauthenticated(keyed: Tuple[LoreServer, Dict[str, str]]) -> None:
    lore, _ = keyed
    view = eth80_files("cup", "cup1")[0]
    for key in (None, "lore_" + "0" * 64):
        with Client(lore.url, key) as client:
            with pytest.raises(UnauthenticatedError) as refused:
                client.classify(view)
            assert (refused.value.status, refused.value.code) == (401, "unauthenticated")
            # Liveness needs no key.
            assert client.health().status == "ok"


def test_robot_is_refused_where_a_tutor_is_needed(keyed: Tuple[LoreServer, Dict[str, str]]) -> None:
    lore, keys = keyed
    views = eth80_files("cup", "cup1")
    with Client(lore.url, keys["tutor"]) as tutor:
        tutor.learn("cup", "cup1", views[:4])
        assert [c.category for c in tutor.classes()] == ["cup"]
        with pytest.raises(ForbiddenError):
            tutor.forget("cup")  # operators only
        with pytest.raises(ForbiddenError):
            tutor.stats()
    with Client(lore.url, keys["robot"]) as robot:
        assert robot.classify(views[10]).category == "cup"
        for call in (
            lambda: robot.learn("cup", "cup2", views[:1]),
            lambda: robot.correct(views[0], "cup", "cup1"),
            lambda: robot.open_teach(("cup", "cup2")),
            lambda: robot.unknowns(),
            lambda: robot.classes(),
        ):
            with pytest.raises(ForbiddenError) as refused:
                call()
            assert (refused.value.status, refused.value.code) == (403, "forbidden")
            assert isinstance(refused.value, AuthError)
            assert "tutor" in refused.value.message
        # Robots observe: their own sessions.
        opened = robot.open_observation()
        assert robot.add_observation_view(opened.id, views[20]).views == 1
        robot.close_observation(opened.id)
    with Client(lore.url, keys["operator"]) as operator:
        stats = operator.stats()
        assert stats.classes == 1 and stats.stored_views == 4
        assert operator.forget("cup").views_removed == 4


def test_refusals_do_not_break_the_next_request(keyed: Tuple[LoreServer, Dict[str, str]]) -> None:
    """The server may drop the connection after refusing a request whose body it did not read; the client
    must not turn that into a failure of the following, unrelated request."""
    lore, keys = keyed
    view = eth80_files("cup", "cup1")[0]
    with Client(lore.url) as anonymous, Client(lore.url, keys["robot"]) as robot:
        for _ in range(150):
            with pytest.raises(UnauthenticatedError):
                anonymous.classify(view)
            assert anonymous.health().status == "ok"
            with pytest.raises(ForbiddenError):
                robot.learn("cup", "cup1", [view])
            opened = robot.open_observation()
            robot.close_observation(opened.id)
