"""The batch commands' executor interface (server.kernel.fanout) and the ``--ray`` option's parsing
(server.cluster), without a cluster; tests/test_cluster.py runs the work on one."""

from __future__ import annotations

import argparse
import concurrent.futures

import pytest

from server.cli import build_parser, main
from server.cluster import ENV_VAR, FAN_OUT_COMMANDS, executor_for, ray_address
from server.kernel.errors import ConfigError
from server.kernel.fanout import InProcess, executor_or_local, local_executor, run_all, width


def square_or_fail(x: int) -> int:
    if x < 0:
        raise ValueError(f"negative: {x}")
    return x * x


def test_run_all_keeps_the_order_of_the_calls_on_every_local_executor():
    calls = [(square_or_fail, x) for x in (3, 1, 2)]
    with local_executor(1) as serial, concurrent.futures.ThreadPoolExecutor(2) as threads:
        assert run_all(serial, calls, "square", progress=False) == [9, 1, 4]
        assert run_all(threads, calls, "square", progress=False) == [9, 1, 4]
        assert (width(serial), width(threads)) == (1, 2)


def test_run_all_raises_a_units_failure():
    with pytest.raises(ValueError, match="negative: -2"):
        run_all(InProcess(), [(square_or_fail, 1), (square_or_fail, -2)], "square", progress=False)


def test_local_executor_refuses_no_jobs():
    with pytest.raises(ConfigError, match="jobs must be an integer >= 1, got 0"):
        local_executor(0)


def test_a_given_executor_is_left_to_its_owner():
    with concurrent.futures.ThreadPoolExecutor(1) as owned:
        with executor_or_local(owned) as pool:
            assert pool is owned
        assert owned.submit(square_or_fail, 2).result() == 4  # not shut down
    with executor_or_local(None, 1) as pool:
        assert isinstance(pool, InProcess)


def test_every_batch_command_takes_ray():
    parser = build_parser()
    for command in FAN_OUT_COMMANDS:
        assert "--ray" in parser._subparsers._group_actions[0].choices[command].format_usage(), command
    # serve's --ray places its live sessions on a cluster; it is no batch command and gets no executor.
    serve = parser.parse_args(["serve", "--ray", "auto"])
    assert serve.live_ray == "auto" and not hasattr(serve, "ray")


def test_the_address_comes_from_the_option_then_the_environment(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    assert ray_address(argparse.Namespace(ray=None)) is None
    assert ray_address(argparse.Namespace()) is None  # a command without --ray
    monkeypatch.setenv(ENV_VAR, "auto")
    assert ray_address(argparse.Namespace(ray=None)) == "auto"
    assert ray_address(argparse.Namespace(ray="10.0.0.2:6379")) == "10.0.0.2:6379"
    with pytest.raises(ConfigError, match="--ray needs an address"):
        ray_address(argparse.Namespace(ray=" "))


def test_a_realtime_pilot_refuses_ray_and_ignores_the_environment(monkeypatch, capsys, tmp_path):
    code = main(["pilot", "p.yaml", "--participants", "1", "--seed", "0", "--db", f"sqlite:///{tmp_path}/x.db",
                 "--realtime", "--ray", "auto"])
    assert code == 2
    assert capsys.readouterr().err == "error: --ray is for headless pilots: a --realtime pilot drives a running server\n"
    monkeypatch.setenv(ENV_VAR, "auto")
    with executor_for(argparse.Namespace(ray=None, realtime=True)) as executor:
        assert executor is None
