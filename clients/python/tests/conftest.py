"""Fixtures: real `lore serve` processes on free loopback ports, and the shared data sets."""

from __future__ import annotations

import os
import re
import shutil
import signal
import ssl
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence, Union

import httpx
import pytest

from lore_client import View, Viewpoint, eth80_viewpoint

REPO = Path(__file__).resolve().parents[3]
LORE_BIN = Path(os.environ.get("LORE_BIN", str(REPO / "target" / "release" / "lore")))
MODEL_DIR = Path(os.environ.get("LORE_MODEL_DIR", str(REPO / "models")))
DATA = Path(os.environ.get("LORE_SHARED_DATA", str(REPO.parent / "shared" / "data")))
ETH80 = DATA / "eth80"
WASHINGTON = DATA / "rgbd-washington"

_LISTENING = re.compile(r"lore (http|grpc) listening on (\S+)")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


class LoreServer:
    """One `lore serve` process with its own data dir; HTTP and gRPC on ports the OS picks."""

    def __init__(
        self,
        extra_args: Sequence[str] = (),
        env: Optional[Dict[str, str]] = None,
        tls_ca: Optional[Path] = None,
    ) -> None:
        if not LORE_BIN.is_file():
            pytest.skip(f"no lore binary at {LORE_BIN}: build it (cargo build --release --bin lore) or set LORE_BIN")
        if not (MODEL_DIR / "efficientnet-lite0.json").is_file():
            pytest.skip(f"no feature model in {MODEL_DIR}: run `lore setup-model` or set LORE_MODEL_DIR")
        self.dir = Path(tempfile.mkdtemp(prefix="lore-py-"))
        self.log_path = self.dir / "serve.log"
        self._log = open(self.log_path, "wb")
        args: List[str] = [
            str(LORE_BIN),
            "serve",
            "--data-dir",
            str(self.dir / "data"),
            "--http-addr",
            "127.0.0.1:0",
            "--grpc-addr",
            "127.0.0.1:0",
            "--model-dir",
            str(MODEL_DIR),
            # Leaves the shared cores to the test process between inference runs.
            "--inference-spinning",
            "false",
            "--shutdown-grace-secs",
            "2",
            *extra_args,
        ]
        full_env = {k: v for k, v in os.environ.items() if not k.startswith("LORE_")}
        full_env.update({"NO_COLOR": "1", "RUST_LOG": "info"})
        full_env.update(env or {})
        self.process = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT, env=full_env)
        scheme = "https" if tls_ca is not None else "http"
        self.http_addr = self._wait_for_address("http")
        self.url = f"{scheme}://{self.http_addr}"
        self._wait_ready(tls_ca)

    def log(self) -> str:
        return _ANSI.sub("", self.log_path.read_text(errors="replace"))

    def _wait_for_address(self, which: str, timeout: float = 60.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for match in _LISTENING.finditer(self.log()):
                if match.group(1) == which:
                    return match.group(2)
            if self.process.poll() is not None:
                raise RuntimeError(f"lore serve exited with {self.process.returncode}:\n{self.log()[-3000:]}")
            time.sleep(0.05)
        raise RuntimeError(f"lore serve did not listen within {timeout} s:\n{self.log()[-3000:]}")

    def _wait_ready(self, tls_ca: Optional[Path], timeout: float = 60.0) -> None:
        verify: Union[ssl.SSLContext, bool] = True
        if tls_ca is not None:
            verify = ssl.create_default_context(cafile=str(tls_ca))
        deadline = time.monotonic() + timeout
        last = ""
        while time.monotonic() < deadline:
            try:
                response = httpx.get(f"{self.url}/readyz", verify=verify, timeout=5)
                if response.status_code == 200:
                    return
                last = response.text
            except httpx.HTTPError as e:
                last = str(e)
            time.sleep(0.1)
        raise RuntimeError(f"lore serve not ready within {timeout} s ({last}):\n{self.log()[-3000:]}")

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._log.close()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture(scope="module")
def server() -> Iterator[LoreServer]:
    """A fresh anonymous server for each test module, so modules do not see each other's classes."""
    lore = LoreServer()
    yield lore
    lore.stop()


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared data absent: {path} (see ../shared/data/README.md; set LORE_SHARED_DATA)")
    return path


def eth80_files(category: str, instance: str) -> List[Path]:
    """The 41 views of one ETH-80 object, in name order."""
    folder = need(ETH80 / category / instance)
    return sorted(p for p in folder.glob("*.jpg"))


def eth80_views(category: str, instance: str) -> List[View]:
    """The views with the viewpoint their names encode."""
    out: List[View] = []
    for p in eth80_files(category, instance):
        vp: Optional[Viewpoint] = eth80_viewpoint(p.name)
        out.append(View(p, viewpoint=vp))
    return out


def washington_views(obj: str, sequence: int, every: int = 1) -> List[View]:
    """RGB-D crops of one Washington object from one camera height, with depth and (where present) mask."""
    category = obj.rsplit("_", 1)[0]
    folder = need(WASHINGTON / category / obj)
    crops = sorted(
        folder.glob(f"{obj}_{sequence}_*_crop.png"),
        key=lambda p: int(p.name.split("_")[-2]),
    )
    out: List[View] = []
    for rgb in crops[::every]:
        stem = str(rgb)[: -len("_crop.png")]
        depth = Path(stem + "_depthcrop.png")
        mask = Path(stem + "_maskcrop.png")
        out.append(View(rgb, depth if depth.exists() else None, mask if mask.exists() else None))
    return out
