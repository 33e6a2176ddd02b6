"Every model-based job of a task's claims spec plans with the planner the planner comparison chose for that task (05)."
from dataclasses import asdict
from pathlib import Path
import pytest
from ksrl.experiments import load_spec, job_config, is_baseline
from ksrl.planning import planner_table, choose_planner

ROOT = Path(__file__).resolve().parents[1]
PLANNER_SPECS = [ROOT / "specs" / "planners.toml", ROOT / "specs" / "planners-7dof.toml"]

def planner_of(cfg) -> str:
    "The planner's name and every setting of its sub-config."
    c = asdict(cfg)
    return f"{c['planner']} {sorted(c[c['planner']].items())}"

@pytest.mark.parametrize("task", ["cartpole", "pendulum", "reacher", "pusher"])
def test_the_claims_spec_uses_the_chosen_planner(task, tmp_path):
    choice = choose_planner(planner_table(ROOT / "results" / "agents" / "planners")[task])
    assert choice["decided"], f"{task}: the planner comparison has not decided ({choice['reason']})"
    chosen = {planner_of(job_config(j)) for spec in PLANNER_SPECS for j in load_spec(spec, root=tmp_path)[1]
              if j.task == task and j.name == choice["choice"]}
    assert len(chosen) == 1, (task, choice["choice"], chosen)
    _, jobs = load_spec(ROOT / "specs" / f"claims-{task}.toml", root=tmp_path)
    model_based = [j for j in jobs if not is_baseline(j.algo)]
    assert model_based
    wrong = [j.where for j in model_based if planner_of(job_config(j)) not in chosen]
    assert not wrong, f"{task}: these jobs do not plan with {choice['choice']} {chosen}: {wrong[:5]}"
