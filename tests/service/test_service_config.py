"""Settings from the environment, the serve command, the load script, the Dockerfile."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from service.core.config import BUNDLED_MODEL_DIR, Settings, available_cpus

ROOT = Path(__file__).resolve().parents[2]


def test_settings_from_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    for key, value in {"GF_MODEL_DIR": str(tmp_path), "GF_WORKERS": "1", "GF_TORCH_THREADS": "1",
                       "GF_MAX_UPLOAD_MB": "5", "GF_MAX_POINTS": "1000", "GF_QUEUE": "3",
                       "GF_TIMEOUT_S": "9.5", "GF_CORS_ORIGINS": "http://a.test, http://b.test",
                       "GF_LOG_LEVEL": "WARNING", "GF_HAND_MODEL": ""}.items():
        monkeypatch.setenv(key, value)
    settings = Settings()
    assert settings.resolved_model_dir == tmp_path and settings.hand_model is None
    assert (settings.workers, settings.torch_threads, settings.queue) == (1, 1, 3)
    assert settings.max_upload_bytes == 5 * 2**20 and settings.max_points == 1000
    assert settings.timeout_s == 9.5 and settings.log_level == "warning"
    assert settings.cors_origins == ["http://a.test", "http://b.test"]


def test_defaults_use_the_bundled_checkpoints_and_all_cores(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GF_MODEL_DIR", raising=False)
    monkeypatch.delenv("GF_TORCH_THREADS", raising=False)
    settings = Settings(workers=1)
    assert settings.resolved_model_dir == BUNDLED_MODEL_DIR
    assert BUNDLED_MODEL_DIR.name == "checkpoints" and BUNDLED_MODEL_DIR.parent.name == "model"
    assert settings.torch_threads == available_cpus()


def test_workers_times_threads_may_not_exceed_cores() -> None:
    cpus = available_cpus()
    with pytest.raises(ValueError, match="exceeds"):
        Settings(workers=cpus, torch_threads=2)
    with pytest.raises(ValueError):
        Settings(max_upload_mb=0)


def test_serve_command_options() -> None:
    from typer.testing import CliRunner

    from training.cli import app

    result = CliRunner().invoke(app, ["serve", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    for option in ("--host", "--port", "--model-dir", "--workers"):
        assert option in result.output


def test_load_script_refuses_other_hosts() -> None:
    sys.path.insert(0, str(ROOT / "scripts"))
    from load import check_loopback

    assert check_loopback("http://127.0.0.1:8000") and check_loopback("http://[::1]:8000")
    for url in ("http://10.0.0.5:8000", "http://example.com", "http://0.0.0.0:8000"):
        with pytest.raises(ValueError, match="non-loopback"):
            check_loopback(url)
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "load.py"), "--url",
                           "http://192.0.2.1:8000"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "non-loopback" in done.stderr


@pytest.mark.slow
def test_load_script_against_a_real_loopback_server(tmp_path: Path) -> None:
    out = tmp_path / "load.json"
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "load.py"),
                           "--start-test-double", "--requests", "4", "--duration", "20",
                           "--concurrency", "1", "2", "--num-grasps", "1", "--json", str(out)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "| 1 | 2 | 4 | 4 |" in done.stdout
    import json

    results = json.loads(out.read_text())["results"]
    assert [r["ok"] for r in results] == [4, 4] and all(r["p95_s"] >= r["p50_s"] for r in results)


def test_dockerfile_runs_the_make_install_and_checks_readiness() -> None:
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    makefile = (ROOT / "Makefile").read_text()
    # The image installs exactly as `make run` does: through the Makefile's venv target.
    assert re.search(r"^RUN make venv VENV=\S+", dockerfile, re.M)
    assert "$(STAMP):" in makefile and re.search(r"^run: \$\(STAMP\)", makefile, re.M)
    assert "download.pytorch.org/whl/cpu" in dockerfile  # CPU torch wheels
    user = re.findall(r"^USER (\S+)", dockerfile, re.M)
    assert user and user[-1] not in ("root", "0")
    assert re.search(r"^HEALTHCHECK .*?/readyz", dockerfile, re.M | re.S)
    assert re.search(r'^CMD \[.*"serve".*"--host", "0\.0\.0\.0"', dockerfile, re.M)
    compose = (ROOT / "docker" / "compose.yaml").read_text()
    assert ":/models" in compose and ":/mano:ro" in compose and "GF_TORCH_THREADS" in compose
