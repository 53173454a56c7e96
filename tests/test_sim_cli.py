"""The simulator through its public adapters and the CLI."""

import subprocess
import sys

import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from crl.sim import gymnasium_env, parallel_env

SMALL = {"num_uavs": 3, "num_obstacles": 2, "image_size": 32, "max_steps": 10}


def crl(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "crl", *args], capture_output=True, text=True, timeout=timeout)


def test_gymnasium_env_passes_the_checker():
    env = gymnasium_env(**SMALL)
    check_env(env, skip_render_check=True)
    env.close()


def test_pettingzoo_parallel_env_passes_the_api_test():
    env = parallel_env(**SMALL)
    parallel_api_test(env, num_cycles=30)
    env.close()


def test_version():
    result = crl("--version")
    assert result.returncode == 0 and result.stdout.startswith("crl ")


@pytest.mark.slow
def test_preview_writes_a_picture_and_a_video(tmp_path):
    result = crl("sim", "preview", "--preset", "smoke", "--shape", "mixed", "--weather", "rain",
                 "--out", str(tmp_path / "p.png"), "--video", str(tmp_path / "p.mp4"))
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "p.png").stat().st_size > 1000 and (tmp_path / "p.mp4").stat().st_size > 1000


@pytest.mark.slow
@pytest.mark.parametrize("args, words", [
    (["--shape", "donut"], ["donut", "cube", "sphere"]),
    (["--weather", "hail"], ["hail", "rain", "fog"]),
    (["--set", "sim.num_uavs=0"], ["num_uavs", "0"]),
    (["--set", "image_size=8"], ["8", "16..512"]),
    (["--config", "missing.yaml"], ["missing.yaml"]),
])
def test_bad_input_is_one_clear_line_and_exit_2(tmp_path, args, words, crl_in_process):
    result = crl_in_process("sim", "preview", "--preset", "smoke", "--out", str(tmp_path / "p.png"), *args)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    message = result.stderr.strip()
    assert len(message.splitlines()) == 1 and all(w in message for w in words), message


@pytest.mark.slow
def test_negative_obstacle_size_from_a_config_file(tmp_path, crl_in_process):
    config = tmp_path / "bad.yaml"
    config.write_text("obstacle_size: -1\n")
    result = crl_in_process("sim", "preview", "--config", str(config), "--out", str(tmp_path / "p.png"))
    assert result.returncode == 2 and "obstacle_size" in result.stderr and "Traceback" not in result.stderr
