"""Suites, shared episodes, the runner's files and the report's layout (scripted and random policies)."""

import csv
import json

import pytest

from crl.config import EvaluateConfig, SimConfig, build
from crl.evaluate import evaluate
from crl.evaluate.flying import run_task
from crl.evaluate.planning import PolicyEntry, Task, parse_policies, plan_tasks
from crl.evaluate.suites import SUITES, episode_seeds, suite_scenarios
from crl.evaluate.trials_file import read_trials

pytestmark = pytest.mark.xdist_group("test_evaluate_runner")  # its module fixtures are built once, on one worker


def test_suites_hold_the_papers_scenarios():
    names = {suite: [s.name for s in suite_scenarios(suite)] for suite in SUITES}
    assert names["shapes"] == ["cube", "sphere", "triangle", "cylinder", "pentahedron", "cuboid", "mixed"]
    assert [s.seen for s in suite_scenarios("shapes")] == [True, True] + [False] * 5
    assert names["weather"] == ["rain", "snow", "dust", "fog"]
    assert [s.seen for s in suite_scenarios("weather")] == [True, False, False, False]
    assert all(s.sim["shape"] == "cube" for s in suite_scenarios("weather"))
    (cuboids,) = suite_scenarios("cuboids")
    assert cuboids.sim == {"shape": "cuboid", "weather": "clear", "num_obstacles": 4}
    assert [s.count for s in suite_scenarios("scale-uavs")] == [2, 4, 6, 8, 10, 12, 14]
    assert [s.sim["num_obstacles"] for s in suite_scenarios("scale-obstacles")] == [2, 4, 6, 8]
    base = build(SimConfig, "smoke")
    assert suite_scenarios("scale-uavs")[-1].config(base).num_uavs == 14


def test_episode_seeds_depend_on_seed_and_index_only():
    assert episode_seeds(0, 0, 3) == episode_seeds(0, 0, 5)[:3]
    assert episode_seeds(0, 0, 3) != episode_seeds(0, 1, 3)
    assert episode_seeds(0, 0, 3) != episode_seeds(7, 0, 3)


def test_parse_policies_labels_and_training_seeds():
    entries = parse_policies(["scripted", "crl=runs/a/policy.pt", "crl=runs/b/policy.pt", "runs/rae/policy.pt"])
    assert [(e.label, e.index) for e in entries] == [("scripted", 0), ("crl", 0), ("crl", 1), ("rae", 0)]


def _task(sim, policies, episodes=2):
    (scenario,) = suite_scenarios("cuboids")
    return Task(scenario, scenario.config(sim), 0, episode_seeds(0, 0, episodes), policies, True)


def test_every_method_meets_the_same_episodes():
    sim = build(SimConfig, "smoke")
    together = run_task(_task(sim, [PolicyEntry("scripted", "scripted"), PolicyEntry("random", "random"),
                                    PolicyEntry("again", "scripted")]))
    alone = run_task(_task(sim, [PolicyEntry("scripted", "scripted")]))

    def by(result, label, *fields):
        return [tuple(t[f] for f in fields) for t in result.trials if t["policy"] == label]

    scene = ("episode", "reset_seed", "agent", "start_goal_distance")
    assert by(together, "scripted", *scene) == by(together, "random", *scene) == by(alone, "scripted", *scene)
    flown = scene + ("outcome", "path_length", "flight_time")
    # The same policy flies the same episodes the same way, whatever else was evaluated beside it.
    assert by(together, "scripted", *flown) == by(together, "again", *flown) == by(alone, "scripted", *flown)
    traj = together.trajectories
    assert set(traj) == {"scripted", "random", "again"}
    assert (traj["scripted"]["starts"] == traj["random"]["starts"]).all()
    assert traj["scripted"]["positions"].shape[1:] == (2, 3)


@pytest.fixture(scope="module")
def shapes_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "shapes"
    cfg = build(EvaluateConfig, "smoke", policies=["scripted", "random"], suite="shapes", episodes=2, seeds=2,
                out=str(out), bootstrap_resamples=200)
    return evaluate(cfg, show_progress=False)


def test_evaluate_writes_trials_metrics_table_and_plots(shapes_run):
    out = shapes_run.out
    for name in ("trials.csv", "metrics.json", "table.md", "trajectories.png", "distance_speed.png"):
        assert (out / name).is_file(), name
    trials = read_trials(out / "trials.csv")
    assert len(trials) == 7 * 2 * 2 * 2 * 2  # scenarios x seeds x episodes x policies x UAVs
    assert shapes_run.trials == len(trials)
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["labels"] == ["scripted", "random"] and len(doc["scenarios"]) == 7
    cube = doc["scenarios"][0]
    rows = [t for t in trials if t["scenario"] == "cube" and t["policy"] == "scripted"]
    assert cube["results"]["scripted"]["success_rate"]["mean"] == pytest.approx(
        sum(t["success"] for t in rows) / len(rows))
    assert cube["results"]["scripted"]["over_seeds"]["success_rate"]["groups"] == 2
    assert set(doc["pooled"]) == {"seen", "unseen"}
    assert doc["pooled"]["unseen"]["scenarios"] == ["triangle", "cylinder", "pentahedron", "cuboid", "mixed"]
    assert "random" in cube["comparisons"] and "scripted" not in cube["comparisons"]


def test_table_has_the_papers_layout(shapes_run):
    table = (shapes_run.out / "table.md").read_text()
    assert "| Obstacle shape | Seen/Unseen | Method | Success rate (%) | SPL (%) |" in table
    assert "Paper: success (%)" in table and "not ours" in table
    lines = [line for line in table.splitlines() if line.startswith("| Triangle | Unseen | Random")]
    assert len(lines) == 1 and ("↓" in lines[0] or "=" in lines[0] or "↑" in lines[0])
    assert "| All unseen | Random |" in table
    assert "How the trials ended" in table and "Over seeds" in table


def test_paper_numbers_sit_beside_ours_for_known_methods(tmp_path):
    # Labels rae and crl map onto the paper's SAC + RAE and CRL rows (both fly scripted here).
    cfg = build(EvaluateConfig, "smoke", policies=["rae=scripted", "crl=scripted"], suite="weather", episodes=1,
                seeds=1, out=str(tmp_path), plots=False, bootstrap_resamples=50)
    table = (evaluate(cfg, show_progress=False).out / "table.md").read_text()
    fog_crl = next(line for line in table.splitlines() if line.startswith("| Fog | Unseen | CRL (ours)"))
    assert "| 69.5 | 59.7 | 2.447/4.786 | 0.379/0.124 |" in fog_crl  # table 6, printed as the paper's
    assert "(= 0.0)" in fog_crl  # the same policy on the same episodes: no difference


@pytest.mark.slow
def test_workers_give_the_same_trials(shapes_run, tmp_path):
    cfg = build(EvaluateConfig, "smoke", policies=["scripted", "random"], suite="shapes", episodes=2, seeds=2,
                out=str(tmp_path), bootstrap_resamples=200, workers=2, plots=False)
    parallel = evaluate(cfg, show_progress=False)
    with open(shapes_run.out / "trials.csv") as a, open(parallel.out / "trials.csv") as b:
        assert list(csv.reader(a)) == list(csv.reader(b))


@pytest.mark.slow
def test_scale_suite_plots_success_against_counts(tmp_path):
    cfg = build(EvaluateConfig, "smoke", policies=["scripted"], suite="scale-obstacles", episodes=1, seeds=1,
                out=str(tmp_path), obstacle_counts=[1, 3], bootstrap_resamples=50)
    result = evaluate(cfg, show_progress=False)
    assert (tmp_path / "scalability.png").is_file()
    assert [s["count"] for s in result.metrics["scenarios"]] == [1, 3]
    assert {t["num_obstacles"] for t in read_trials(tmp_path / "trials.csv")} == {1, 3}


def test_tasks_split_by_policy_file_keep_one_file_in_one_task():
    """With workers, each (scenario, seed) splits by policy file; a file listed twice (best = last) stays whole."""
    from crl.evaluate.planning import plan_tasks

    cfg = build(EvaluateConfig, "smoke", suite="generalisation", seeds=2, episodes=1, policies=["scripted"])
    entries = parse_policies(["a=runs/a/policy.pt", "b=runs/b/policy.pt", "a-last=runs/a/policy.pt", "scripted"])
    whole, split = plan_tasks(cfg, entries), plan_tasks(cfg, entries, by_policy=True)
    assert len(whole) == 4 * 2 and all(t.policies == entries for t in whole)  # cube, sphere, mixed, none
    assert len(split) == 4 * 2 * 3
    assert [[e.label for e in t.policies] for t in split[:3]] == [["a", "a-last"], ["b"], ["scripted"]]
    assert [(t.scenario.name, t.eval_seed) for t in split[::3]] == [(t.scenario.name, t.eval_seed) for t in whole]


def test_arm_labels_name_their_method_even_with_hyphens():
    from crl.evaluate.paper import is_rae_arm, split_arm
    from crl.evaluate.tables import method_name

    assert split_arm("rae-flown-frozen-last") == ("rae-flown", "frozen-last")
    assert split_arm("rae-frozen") == ("rae", "frozen") and split_arm("crl") == ("crl", "")
    assert split_arm("autoaugment-scratch") == ("autoaugment", "scratch")
    assert split_arm("my-run") == ("my", "run")  # no registered name: its first hyphen
    assert method_name("rae-flown-frozen") == "SAC + RAE (flown view), frozen"
    assert method_name("crl-frozen-last") == "CRL (ours), frozen, last"
    assert is_rae_arm("rae-flown-frozen") and is_rae_arm("rae-frozen") and not is_rae_arm("crl-frozen")


def test_a_trained_policy_acting_on_the_flying_uavs_only_flies_the_same_trials(smoke_policy, monkeypatch):
    """``fly_episode`` hands a crl policy the UAVs still flying (the convolutions skip the others): the trials are
    those of a pass over every UAV at each step, bit for bit."""
    from crl.finetune.policy_file import TrainedPolicy

    cfg = build(EvaluateConfig, "smoke", policies=[f"trained={smoke_policy}"], episodes=4, seeds=1, out="unused",
                sim={"num_uavs": 4, "max_steps": 30})
    task = plan_tasks(cfg, parse_policies(cfg.policies))[0]
    act, masks = TrainedPolicy.act, []
    monkeypatch.setattr(TrainedPolicy, "act",
                        lambda self, obs, flying=None: masks.append(flying) or act(self, obs, flying))
    flown = {}
    for flag in (True, False):
        monkeypatch.setattr(TrainedPolicy, "acts_on_flying", flag)
        flown[flag] = run_task(task).trials
    assert flown[True] == flown[False] and len(flown[True]) == 4 * 4
    assert any(mask is not None and 0 < mask.sum() < len(mask) for mask in masks), "no step had UAVs landed or crashed"
