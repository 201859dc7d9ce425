"""Service fixtures: apps built by ``create_app`` around the honest test double."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from service_doubles import double_factory, make_settings, write_checkpoint

from service.main import create_app

_HERE = Path(__file__).resolve().parent


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # starlette's TestClient warns that it will move from httpx to httpx2; not our concern.
    for item in items:
        if _HERE in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.filterwarnings("ignore:Using `httpx`"))


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two checkpoints: ``alpha`` (the default, first by file name) and ``beta``."""
    directory = tmp_path_factory.mktemp("models")
    write_checkpoint(directory / "a.safetensors", "alpha", {"contact_ratio_pct": 88.0})
    write_checkpoint(directory / "b.safetensors", "beta")
    return directory


@pytest.fixture
def make_client(model_dir: Path) -> Iterator[Callable[..., Any]]:
    """``make_client(double_kwargs=None, **settings)`` -> a started TestClient."""
    from fastapi.testclient import TestClient

    clients: list[Any] = []

    def make(double_kwargs: dict[str, Any] | None = None, **overrides: Any) -> Any:
        directory = overrides.pop("model_dir", model_dir)
        factory = double_factory(**(double_kwargs or {}))
        app = create_app(make_settings(directory, **overrides), generator_factory=factory)
        client = TestClient(app, raise_server_exceptions=False)
        client.__enter__()
        client.doubles = factory.doubles  # type: ignore[attr-defined]
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)


@pytest.fixture
def client(make_client: Callable[..., Any]) -> Any:
    return make_client()
