"""Failures arrive as exceptions carrying the HTTP status and the server's stable code."""

from __future__ import annotations

import socket

import pytest

from conftest import LoreServer, eth80_files
from lore_client import (
    Client,
    InvalidInputError,
    LoreError,
    NotFoundError,
    TransportError,
)


@pytest.fixture(scope="module")
def client(server: LoreServer) -> Client:
    client = Client(server.url)
    client.learn("cup", "cup1", eth80_files("cup", "cup1")[:4])
    return client


def test_bad_image(client: Client) -> None:
    with pytest.raises(InvalidInputError) as bad:
        client.classify(b"this is not a png")
    assert (bad.value.status, bad.value.code) == (400, "invalid_image")
    assert "rgb" in bad.value.message
    assert isinstance(bad.value, LoreError)
    # Depth of the wrong size is the same family.
    with pytest.raises(InvalidInputError) as mismatch:
        client.classify(eth80_files("cup", "cup2")[0], depth=(4, 4, 1, bytes(32)))
    assert mismatch.value.code == "invalid_image"


def test_unknown_sessions(client: Client) -> None:
    for call in (
        lambda: client.teach_status("no-such-session"),
        lambda: client.offer_view("no-such-session", eth80_files("cup", "cup2")[0]),
        lambda: client.commit_teach("no-such-session"),
        lambda: client.add_observation_view("no-such-session", eth80_files("cup", "cup2")[0]),
        lambda: client.close_observation("no-such-session"),
    ):
        with pytest.raises(NotFoundError) as missing:
            call()
        assert (missing.value.status, missing.value.code) == (404, "not_found")


def test_bad_labels_and_missing_classes(client: Client) -> None:
    with pytest.raises(InvalidInputError) as bad:
        client.learn("a/b", None, eth80_files("cup", "cup2")[:1])
    assert bad.value.code == "invalid_label"
    with pytest.raises(NotFoundError):
        client.forget("never-learned")
    with pytest.raises(NotFoundError) as unknown:
        client.unknown(987654)
    assert unknown.value.code == "unknown_not_found"


def test_bad_policy_is_refused_before_a_session_opens(client: Client) -> None:
    with pytest.raises(InvalidInputError) as bad:
        client.open_teach(("cup", "cup9"), policy={"patience": "many"})
    assert bad.value.status in (400, 422) and bad.value.code == "invalid_request"
    assert client.teach_sessions() == []


def test_network_errors_are_wrapped() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # Nothing listens on the port once it is closed.
    with Client(f"http://127.0.0.1:{port}", timeout=2) as client:
        with pytest.raises(TransportError) as down:
            client.health()
    assert down.value.status is None and down.value.code == "transport_error"


def test_timeouts_are_transport_errors(server: LoreServer) -> None:
    with Client(server.url, timeout=0.000001) as client:
        with pytest.raises(TransportError) as slow:
            client.classify(eth80_files("cup", "cup2")[0])
    assert slow.value.code in ("timeout", "transport_error")
