"""``haptinet agent``'s options: parsing, the token rule, the server URL."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

import devices.agent.runner
from devices.agent.cli import configure_parser, main
from devices.agent.config import AgentConfig, terminal_url
from devices.agent.device_spec import DeviceSpec


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="haptinet agent")
    configure_parser(p)
    return p


@pytest.mark.parametrize(
    ("server", "url"),
    [
        ("ws://127.0.0.1:8080", "ws://127.0.0.1:8080/ws/terminal"),
        ("ws://127.0.0.1:8080/", "ws://127.0.0.1:8080/ws/terminal"),
        ("127.0.0.1:9000", "ws://127.0.0.1:9000/ws/terminal"),
        ("wss://clinic.example/haptinet/ws/terminal", "wss://clinic.example/haptinet/ws/terminal"),
        ("http://host:1", "ws://host:1/ws/terminal"),
    ],
)
def test_terminal_url(server: str, url: str) -> None:
    assert terminal_url(server) == url


@pytest.mark.parametrize("bad", ["ftp://host", "ws://", "ws://host:70000"])
def test_bad_server_urls_are_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="server URL"):
        terminal_url(bad)


def test_help_has_an_example_and_the_device_keys(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        parser().parse_args(["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    assert "haptinet agent --token" in text
    assert "seed, member, group, population" in text
    assert "~500" in text  # what a real robot should spin


def test_a_bad_device_spec_is_an_argument_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        parser().parse_args(["--token", "t", "--device", "robot:port=1"])
    assert info.value.code == 2
    assert "unknown device kind 'robot'; expected sim" in capsys.readouterr().err


def test_the_token_is_required(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("HAPTINET_TOKEN", raising=False)
    assert main(parser().parse_args([])) == 2
    assert "token is required" in capsys.readouterr().err


def test_options_and_the_environment_token_reach_the_agent(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[AgentConfig] = []
    monkeypatch.setattr(devices.agent.runner, "run_agent", lambda c: seen.append(c) or 0)
    monkeypatch.setenv("HAPTINET_TOKEN", "from-env")
    argv = "--server 10.0.0.2:8080 --device sim:seed=3,member=1 --spin-us 500 --log-dir logs"
    args = parser().parse_args([*argv.split(), "--exit-after-trials", "2", "--quiet"])
    assert main(args) == 0
    (config,) = seen
    assert config.token == "from-env"
    assert config.url == "ws://10.0.0.2:8080/ws/terminal"
    assert config.device == DeviceSpec(seed=3, member=1)
    assert config.spin_us == 500.0 and config.exit_after_trials == 2 and config.quiet
    assert str(config.log_dir) == "logs"


@pytest.mark.parametrize(
    "argv",
    [
        ["--server", "ws://a:8080", "--server", "b:8081", "--server", "ws://c:8082/ws/terminal"],
        ["--server", "ws://a:8080,b:8081", "--server", "ws://c:8082/ws/terminal"],
        ["--server", "ws://a:8080, b:8081,,ws://c:8082/ws/terminal,ws://a:8080"],
    ],
)
def test_a_clusters_nodes_repeated_or_as_a_comma_list(
    monkeypatch: pytest.MonkeyPatch, argv: list[str]
) -> None:
    seen: list[AgentConfig] = []
    monkeypatch.setattr(devices.agent.runner, "run_agent", lambda c: seen.append(c) or 0)
    assert main(parser().parse_args(["--token", "t", *argv])) == 0
    (config,) = seen
    # In the order given, each once: the first is where the agent starts.
    assert config.urls == (
        "ws://a:8080/ws/terminal",
        "ws://b:8081/ws/terminal",
        "ws://c:8082/ws/terminal",
    )


def test_the_help_says_how_to_give_a_clusters_nodes(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        parser().parse_args(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "repeat it or give a comma list" in text
    assert "--server ws://node-a:8080,ws://node-b:8080" in text


@pytest.mark.parametrize(
    ("argv", "said"),
    [(["--server", ","], "--server is empty"), (["--server", "ws://a,ftp://b"], "server URL")],
)
def test_a_bad_server_list_is_refused(
    argv: list[str], said: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(parser().parse_args(["--token", "t", *argv])) == 2
    assert said in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["-1", "1000", "x"])
def test_spin_is_bounded(bad: str) -> None:
    with pytest.raises(SystemExit):
        parser().parse_args(["--spin-us", bad])


def test_a_ca_file_that_is_not_a_certificate_is_refused_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing, garbage = tmp_path / "none.pem", tmp_path / "garbage.pem"
    garbage.write_text("not a certificate\n")
    for path in (missing, garbage):
        args = parser().parse_args(["--token", "T", "--server", "wss://x", "--ca-file", str(path)])
        assert main(args) == 2
        err = capsys.readouterr().err
        assert f"--ca-file {path}:" in err, err
