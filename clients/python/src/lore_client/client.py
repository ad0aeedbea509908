"""The HTTP client."""

from __future__ import annotations

import os
import ssl
import time
from typing import (
    Any,
    Callable,
    Dict,
    Iterable,
    Iterator,
    List,
    Mapping,
    Optional,
    Sequence,
    Tuple,
    Type,
    Union,
)
from types import TracebackType
from urllib.parse import quote

import httpx

from . import errors
from .images import ImageLike, crop_json, encode_image
from .types import (
    BoxLike,
    ClassInfo,
    Classification,
    FrameResult,
    Forgotten,
    Health,
    Json,
    LabelLike,
    LabelledUnknown,
    LearnResult,
    ObservationClosed,
    ObservationOpened,
    ObservationResult,
    ObservationStep,
    Belief,
    Stats,
    StoredView,
    TeachCommitted,
    TeachResult,
    TeachStatus,
    Unknown,
    UnknownPage,
    View,
    ViewLike,
    Viewpoint,
    WhoAmI,
    to_box,
    to_label,
)

#: Examples sent per ``POST /v1/examples``: keeps bodies well under the server's default 32 MiB limit.
LEARN_BATCH = 16

PathLike = Union[str, "os.PathLike[str]"]


def _as_view(view: ViewLike) -> View:
    return view if isinstance(view, View) else View(rgb=view)


def _crop_of(view: View) -> Json:
    return crop_json(view.rgb, view.depth, view.mask)


class Client:
    """A client of one lore server.

    ``api_key`` is sent as ``authorization: Bearer``. For ``https://`` servers, ``ca_cert`` names the PEM bundle
    to trust (as the ``lore`` command line does); ``verify`` may instead be ``True`` (system roots), ``False``
    or an ``ssl.SSLContext``. ``client_cert`` is ``(cert, key)`` PEM files for mutual TLS. ``timeout`` is in
    seconds per request.
    """

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8080",
        api_key: Optional[str] = None,
        *,
        ca_cert: Optional[PathLike] = None,
        verify: Union[bool, ssl.SSLContext, None] = None,
        client_cert: Optional[Tuple[PathLike, PathLike]] = None,
        timeout: float = 60.0,
        transport: Optional[httpx.BaseTransport] = None,
    ) -> None:
        if ca_cert is not None and verify is not None:
            raise ValueError("give ca_cert or verify, not both")
        tls: Union[bool, ssl.SSLContext]
        if ca_cert is not None or client_cert is not None:
            context = ssl.create_default_context(cafile=None if ca_cert is None else os.fspath(ca_cert))
            if ca_cert is None and verify is False:
                context.check_hostname = False
                context.verify_mode = ssl.CERT_NONE
            if client_cert is not None:
                context.load_cert_chain(os.fspath(client_cert[0]), os.fspath(client_cert[1]))
            tls = context
        else:
            tls = True if verify is None else verify
        headers = {"user-agent": "lore-client-python/0.1"}
        if api_key is not None:
            headers["authorization"] = f"Bearer {api_key}"
        self.base_url = base_url.rstrip("/")
        self._maybe_closed = False
        self._http = httpx.Client(
            base_url=self.base_url, headers=headers, verify=tls, timeout=timeout, transport=transport
        )

    # -- plumbing

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self,
        exc_type: Optional[Type[BaseException]],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> None:
        self.close()

    def _send(
        self,
        method: str,
        path: str,
        *,
        json: Any = None,
        params: Optional[Mapping[str, Any]] = None,
        ok: Sequence[int] = (),
    ) -> httpx.Response:
        response = self._request(method, path, json=json, params=params)
        # A refusal sent before the body was read (401, 403, 404 route, 405) may be followed by the server
        # closing the connection without saying so; the next request on it then gets no answer at all.
        self._maybe_closed = json is not None and response.status_code >= 400
        if response.is_success or response.status_code in ok:
            return response
        try:
            body: Any = response.json()
        except ValueError:
            body = None
        error = errors.error_for(response.status_code, body, response.headers.get("retry-after"))
        if not error.message:
            error.message = response.text[:200]
        raise error

    def _request(
        self, method: str, path: str, *, json: Any, params: Optional[Mapping[str, Any]]
    ) -> httpx.Response:
        # Retried only where the request cannot have reached the server's handlers twice: a GET, or a
        # request on the connection the server dropped after its previous refusal (it sent nothing back,
        # so it never read this request).
        retry = method in ("GET", "HEAD") or self._maybe_closed
        for attempt in (0, 1):
            try:
                return self._http.request(method, path, json=json, params=params)
            except httpx.TimeoutException as e:
                raise errors.TimeoutError(None, "timeout", str(e) or type(e).__name__) from e
            except httpx.RemoteProtocolError as e:
                if attempt == 0 and retry and "without sending a response" in str(e):
                    self._maybe_closed = False
                    continue
                raise errors.TransportError(None, "transport_error", str(e) or type(e).__name__) from e
            except httpx.HTTPError as e:
                raise errors.TransportError(None, "transport_error", str(e) or type(e).__name__) from e
        raise AssertionError("unreachable")

    def _json(self, method: str, path: str, **kwargs: Any) -> Json:
        data = self._send(method, path, **kwargs).json()
        if not isinstance(data, dict):
            raise errors.ServerError(None, "invalid_response", f"expected a JSON object from {path}")
        return data

    # -- health and identity

    def health(self) -> Health:
        """``GET /healthz``: the process is alive."""
        return Health(str(self._json("GET", "/healthz")["status"]))

    def ready(self) -> Health:
        """``GET /readyz``: ``status`` ``ready``, or the reason it is not (answered, not raised)."""
        data = self._send("GET", "/readyz", ok=(503,)).json()
        return Health(str(data.get("status", "")), data.get("reason"))

    def whoami(self) -> WhoAmI:
        data = self._json("GET", "/v1/whoami")
        return WhoAmI(str(data["actor"]), str(data["role"]), bool(data["authenticated"]), list(data["may"]))

    def openapi(self) -> Json:
        return self._json("GET", "/openapi.json")

    # -- recognition

    def classify(
        self,
        rgb: ImageLike,
        depth: Optional[ImageLike] = None,
        mask: Optional[ImageLike] = None,
        top_k: Optional[int] = None,
    ) -> Classification:
        """Classifies one crop (``POST /v1/classify``)."""
        body: Json = {"crop": crop_json(rgb, depth, mask)}
        if top_k is not None:
            body["top_k"] = top_k
        return Classification.from_json(self._json("POST", "/v1/classify", json=body))

    def classify_frame(
        self,
        rgb: ImageLike,
        depth: Optional[ImageLike] = None,
        boxes: Sequence[BoxLike] = (),
        labels: Optional[ImageLike] = None,
        top_k: Optional[int] = None,
        frame_id: Optional[str] = None,
    ) -> FrameResult:
        """Classifies every object of a whole frame (``POST /v1/frames``): one per box, or, with no boxes and
        a label image, one per label. Objects come back in box order (ascending label without boxes)."""
        body: Json = {"rgb": encode_image(rgb), "boxes": [to_box(b) for b in boxes]}
        if depth is not None:
            body["depth"] = encode_image(depth)
        if labels is not None:
            body["labels"] = encode_image(labels)
        if top_k is not None:
            body["top_k"] = top_k
        if frame_id is not None:
            body["frame_id"] = frame_id
        return FrameResult.from_json(self._json("POST", "/v1/frames", json=body))

    # -- learning

    def learn(self, category: str, instance: Optional[str], views: Iterable[ViewLike]) -> List[LearnResult]:
        """Learns labelled views (``POST /v1/examples``), a batch at a time; each answer is durable."""
        label = to_label((category, instance)).to_json()
        results: List[LearnResult] = []
        batch: List[Json] = []

        def flush() -> None:
            if batch:
                data = self._json("POST", "/v1/examples", json={"examples": batch})
                results.extend(LearnResult.from_json(r) for r in data["results"])
                batch.clear()

        for view in views:
            batch.append({"crop": _crop_of(_as_view(view)), "label": label})
            if len(batch) >= LEARN_BATCH:
                flush()
        flush()
        return results

    def correct(
        self,
        rgb: ImageLike,
        category: str,
        instance: Optional[str] = None,
        *,
        depth: Optional[ImageLike] = None,
        mask: Optional[ImageLike] = None,
        predicted: Optional[LabelLike] = None,
    ) -> LearnResult:
        """Teaches the right label of a crop the service got wrong (``POST /v1/corrections``); ``predicted``
        is what it had answered, counted in the accuracy figures."""
        body: Json = {"crop": crop_json(rgb, depth, mask), "label": to_label((category, instance)).to_json()}
        if predicted is not None:
            body["predicted"] = to_label(predicted).to_json()
        return LearnResult.from_json(self._json("POST", "/v1/corrections", json=body))

    def forget(self, category: str, instance: Optional[str] = None) -> Forgotten:
        """Forgets a category, or one instance of it (``POST /v1/classes:forget``)."""
        body = to_label((category, instance)).to_json()
        return Forgotten.from_json(self._json("POST", "/v1/classes:forget", json=body))

    def classes(self) -> List[ClassInfo]:
        return [ClassInfo.from_json(c) for c in self._json("GET", "/v1/classes")["classes"]]

    def views(self, category: str, instance: Optional[str] = None) -> List[StoredView]:
        """The kept views of a category or instance."""
        path = f"/v1/classes/{quote(category, safe='')}"
        if instance is not None:
            path += f"/{quote(instance, safe='')}"
        return [StoredView.from_json(v) for v in self._json("GET", path + "/views")["views"]]

    def stats(self) -> Stats:
        return Stats.from_json(self._json("GET", "/v1/stats"))

    def wait_calibrated(self, timeout: float = 30.0, interval: float = 0.1) -> Stats:
        """Waits until the held-out calibration describes the knowledge as it is now (needs an operator's key,
        as ``stats``). The server refits it with every learning batch before acknowledging the batch, so after
        an acknowledged learn this returns at once; it is kept for servers that refitted in the background."""
        deadline = time.monotonic() + timeout
        while True:
            stats = self.stats()
            if stats.calibration_current:
                return stats
            if time.monotonic() >= deadline:
                raise errors.TimeoutError(None, "timeout", f"calibration not current after {timeout} s")
            time.sleep(interval)

    # -- teaching sessions

    def open_teach(
        self,
        label: LabelLike,
        *,
        policy: Optional[Mapping[str, Any]] = None,
        augment: Optional[Mapping[str, Any]] = None,
    ) -> TeachStatus:
        body: Json = {"label": to_label(label).to_json()}
        if policy is not None:
            body["policy"] = dict(policy)
        if augment is not None:
            body["augment"] = dict(augment)
        return TeachStatus.from_json(self._json("POST", "/v1/teach", json=body))

    def offer_views(self, session: str, views: Iterable[ViewLike], *, wait: bool = True) -> TeachStatus:
        """Offers views to a teaching session; with ``wait`` the answer is the status after they were
        processed (``capture_more`` says whether to go on)."""
        crops: List[Json] = []
        points: List[Json] = []
        listed = [_as_view(v) for v in views]
        with_points = [v.viewpoint for v in listed if v.viewpoint is not None]
        if with_points and len(with_points) != len(listed):
            raise ValueError("give a viewpoint for every view or for none")
        for view in listed:
            crops.append(_crop_of(view))
            if view.viewpoint is not None:
                points.append(view.viewpoint.to_json())
        body: Json = {"crops": crops}
        if points:
            body["viewpoints"] = points
        params = None if wait else {"wait": "false"}
        data = self._json("POST", f"/v1/teach/{quote(session, safe='')}/views", json=body, params=params)
        return TeachStatus.from_json(data)

    def offer_view(self, session: str, view: ViewLike, *, wait: bool = True) -> TeachStatus:
        return self.offer_views(session, [view], wait=wait)

    def teach_status(self, session: str) -> TeachStatus:
        return TeachStatus.from_json(self._json("GET", f"/v1/teach/{quote(session, safe='')}"))

    def teach_sessions(self) -> List[TeachStatus]:
        return [TeachStatus.from_json(s) for s in self._json("GET", "/v1/teach")["sessions"]]

    def commit_teach(self, session: str) -> TeachCommitted:
        """Learns the views the session trained on into the live network and keeps only those."""
        return TeachCommitted.from_json(self._json("POST", f"/v1/teach/{quote(session, safe='')}/commit"))

    def abort_teach(self, session: str) -> TeachStatus:
        return TeachStatus.from_json(self._json("DELETE", f"/v1/teach/{quote(session, safe='')}"))

    def teach(
        self,
        label: LabelLike,
        views: Iterable[ViewLike],
        *,
        policy: Optional[Mapping[str, Any]] = None,
        augment: Optional[Mapping[str, Any]] = None,
    ) -> TeachResult:
        """Teaches one object: offers views one at a time until the server says to stop capturing (or the
        views run out), then commits. Views after the stop are not read from the iterable. On any failure
        the session is aborted, so it leaves nothing."""
        opened = self.open_teach(label, policy=policy, augment=augment)
        status = opened
        offered = 0
        try:
            for view in views:
                status = self.offer_view(opened.id, view)
                offered += 1
                if not status.capture_more:
                    break
            committed = self.commit_teach(opened.id)
        except BaseException:
            try:
                self.abort_teach(opened.id)
            except errors.LoreError:
                pass
            raise
        return TeachResult(offered=offered, status=status, committed=committed)

    # -- observation sessions

    def open_observation(self, policy: Optional[Mapping[str, Any]] = None) -> ObservationOpened:
        body: Json = {} if policy is None else {"policy": dict(policy)}
        data = self._json("POST", "/v1/observe", json=body)
        return ObservationOpened(str(data["id"]), dict(data.get("policy", {})))

    def add_observation_view(self, session: str, view: ViewLike) -> ObservationStep:
        v = _as_view(view)
        body: Json = {"crop": _crop_of(v)}
        if v.viewpoint is not None:
            body["viewpoint"] = v.viewpoint.to_json()
        data = self._json("POST", f"/v1/observe/{quote(session, safe='')}/views", json=body)
        return ObservationStep.from_json(data)

    def observation(self, session: str) -> Belief:
        return Belief.from_json(self._json("GET", f"/v1/observe/{quote(session, safe='')}"))

    def close_observation(self, session: str) -> ObservationClosed:
        return ObservationClosed.from_json(self._json("DELETE", f"/v1/observe/{quote(session, safe='')}"))

    def observe(
        self,
        first: ViewLike,
        view_for: Callable[[Viewpoint], Optional[ViewLike]],
        *,
        policy: Optional[Mapping[str, Any]] = None,
        max_views: Optional[int] = None,
    ) -> ObservationResult:
        """Observes one object: posts ``first``, then, until the server says ``done``, asks ``view_for`` for
        the view at the suggested ``next_view`` and posts it. Stops early when no view is suggested,
        ``view_for`` returns ``None`` or ``max_views`` were posted; always closes the session. A view from
        ``view_for`` without a viewpoint is sent as taken from the suggested one."""
        opened = self.open_observation(policy)
        steps: List[ObservationStep] = []
        sent: List[Optional[Viewpoint]] = []
        try:
            view: Optional[View] = _as_view(first)
            while view is not None:
                steps.append(self.add_observation_view(opened.id, view))
                sent.append(view.viewpoint)
                last = steps[-1]
                if last.done or last.next_view is None:
                    break
                if max_views is not None and len(steps) >= max_views:
                    break
                suggested = last.next_view
                chosen = view_for(suggested)
                if chosen is None:
                    break
                view = _as_view(chosen)
                if view.viewpoint is None:
                    view = View(view.rgb, view.depth, view.mask, suggested)
        except BaseException:
            try:
                self.close_observation(opened.id)
            except errors.LoreError:
                pass
            raise
        closed = self.close_observation(opened.id)
        return ObservationResult(id=opened.id, steps=steps, closed=closed, viewpoints=sent)

    # -- the unknown queue

    def unknowns(self, limit: Optional[int] = None, before: Optional[int] = None) -> UnknownPage:
        """One page of the queue, newest first; pass ``next_cursor`` as ``before`` for the next."""
        params: Dict[str, Any] = {}
        if limit is not None:
            params["limit"] = limit
        if before is not None:
            params["before"] = before
        return UnknownPage.from_json(self._json("GET", "/v1/unknowns", params=params))

    def iter_unknowns(self, page_size: int = 50) -> Iterator[Unknown]:
        """Every queued unknown, newest first, page by page."""
        before: Optional[int] = None
        while True:
            page = self.unknowns(limit=page_size, before=before)
            yield from page.unknowns
            if page.next_cursor is None or not page.unknowns:
                return
            before = page.next_cursor

    def unknown(self, unknown_id: int) -> Unknown:
        return Unknown.from_json(self._json("GET", f"/v1/unknowns/{int(unknown_id)}"))

    def unknown_crop(self, unknown_id: int) -> bytes:
        """The queued crop as PNG bytes."""
        return self._send("GET", f"/v1/unknowns/{int(unknown_id)}/crop").content

    def label_unknown(self, unknown_id: int, category: str, instance: Optional[str] = None) -> LabelledUnknown:
        """Learns the queued crop under this label (counted as a correction) and removes it from the queue."""
        body = to_label((category, instance)).to_json()
        return LabelledUnknown.from_json(self._json("POST", f"/v1/unknowns/{int(unknown_id)}/label", json=body))

    def dismiss_unknown(self, unknown_id: int) -> Unknown:
        return Unknown.from_json(self._json("DELETE", f"/v1/unknowns/{int(unknown_id)}"))

    # -- operator

    def fit_calibration(self) -> Json:
        return self._json("POST", "/v1/calibration/fit")


__all__ = ["Client", "LEARN_BATCH"]
