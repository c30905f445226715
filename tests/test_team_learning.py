"""The team learner: the centralised expert (team-rollout), the shared team network (team-net), its files
and its training by DAgger (clarity-gym train --algo dagger)."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

import clarity_gym  # noqa: F401
from agents import make_policy
from clarity_gym.imitation import DaggerSettings, train_dagger
from clarity_gym.team_net import TeamFeatures, TeamNet, load_team_net, net_actions, read_header, save_team_net

ENV = "ClarityCoverageTeamDecay-v0"


def _obs(n=3, seed=0, **kw):
    env = gym.make_vec(ENV, num_envs=n, **kw)
    obs, _ = env.reset(seed=seed)
    for _ in range(3):
        obs, *_ = env.step(np.random.default_rng(seed).uniform(-1, 1, (n, env.unwrapped.config.n_robots, 2)))
    return env, obs


# --------------------------------------------------------------------------------------- the expert
def test_rollout_choice_scores_no_worse_than_lloyd_under_the_model():
    env, obs = _obs(4, seed=3)
    pol = make_policy("team-rollout:horizon=4,headings=6", env)
    st = pol.initial_state(4)
    chosen, _ = pol.act(obs, st)
    base, _ = pol.base.act(obs, st)
    s0 = pol.plan_state(obs)
    cost = {name: pol._rollout(s0, {k: v.copy() for k, v in st.items()}, np.asarray(a, dtype=np.float64))
            for name, a in (("chosen", chosen), ("base", base))}
    assert np.all(cost["chosen"] <= cost["base"] + 1e-9)
    assert not np.array_equal(chosen, base)  # it does change some moves


def test_rollout_is_deterministic_and_checks_its_options():
    env, obs = _obs(2, seed=1)
    a1, _ = make_policy("team-rollout:horizon=3", env).act(obs, {"goal": np.full((2, 4), -1)})
    a2, _ = make_policy("team-rollout:horizon=3", env).act(obs, {"goal": np.full((2, 4), -1)})
    np.testing.assert_array_equal(a1, a2)
    for spec, word in (("team-rollout:horizon=0", "horizon"), ("team-rollout:headings=2", "headings"),
                       ("team-rollout:base=greedy", "base"), ("team-rollout:passes=9", "passes")):
        with pytest.raises(ValueError, match=word):
            make_policy(spec, env)
    with pytest.raises(ValueError, match="team env"):
        make_policy("team-rollout", gym.make("ClarityCoverageDecay-v0"))


def test_rollout_scores_every_candidate_and_keeps_the_cheapest():
    env, obs = _obs(3, seed=5)
    pol = make_policy("team-rollout:horizon=3,headings=6", env)
    st = pol.initial_state(3)
    chosen, _ = pol.act(obs, st)
    c = pol.candidate_costs
    assert c.shape == (3, 4, 6 + 2) and np.all(np.isfinite(c))
    best = c.argmin(-1)
    base, _ = pol.base.act(obs, st)
    moves = np.concatenate([np.asarray(base, np.float64)[:, :, None],
                            np.broadcast_to(pol._moves, (3, 4, *pol._moves.shape))], 2)
    picked = np.take_along_axis(moves, best[..., None, None], 2)[:, :, 0]
    np.testing.assert_allclose(chosen, picked, atol=1e-6)  # each robot flies its cheapest candidate
    s0 = pol.plan_state(obs)  # robot 0's first candidate is the base's joint move
    np.testing.assert_allclose(c[:, 0, 0], pol._rollout(s0, {k: v.copy() for k, v in st.items()},
                                                        np.asarray(base, dtype=np.float64)), rtol=1e-6)


# --------------------------------------------------------------------------------------- features, net
@pytest.mark.parametrize("n_robots", [2, 4, 8])
def test_net_is_invariant_to_the_order_of_the_robots(n_robots):
    env, obs = _obs(2, seed=n_robots, n_robots=n_robots)
    feats = TeamFeatures(env.unwrapped.config)
    import torch

    torch.manual_seed(0)
    net = TeamNet(n_position=feats.n_position)
    a = net_actions(net, feats(obs)).reshape(2, n_robots, 2)
    perm = np.random.default_rng(0).permutation(n_robots)
    pobs = dict(obs)
    pobs["state"] = obs["state"].reshape(2, n_robots, -1)[:, perm].reshape(2, -1)
    b = net_actions(net, feats(pobs)).reshape(2, n_robots, 2)
    np.testing.assert_allclose(b, a[:, perm], atol=1e-5)


def test_ranged_sharing_masks_robots_out_of_reach():
    env, obs = _obs(2, seed=4, sharing="range", comm_radius=0.2)
    cfg = env.unwrapped.config
    f = TeamFeatures(cfg)(obs)
    x = obs["state"].reshape(2, 4, -1)[..., :2]
    d = np.sqrt(((x[:, :, None] - x[:, None]) ** 2).sum(-1))
    within = ((d <= 0.2).sum(-1) - 1).reshape(-1)  # neighbours of each robot
    np.testing.assert_array_equal(f["mask"].sum(1), within)
    np.testing.assert_array_equal(f["glob"][:, 3].sum((1, 2)), within)


def test_team_net_file_round_trip_and_refused_headers(tmp_path):
    env, obs = _obs(2)
    feats = TeamFeatures(env.unwrapped.config)
    net = TeamNet(n_position=feats.n_position, width=32, token=8)
    p = save_team_net(net, tmp_path / "net", env_id=ENV)
    loaded, header = load_team_net(p)
    np.testing.assert_array_equal(net_actions(loaded, feats(obs)), net_actions(net, feats(obs)))
    pol = make_policy(f"team-net:{p}", env)
    assert pol.act(obs, None)[0].shape == (2, 4, 2)

    from safetensors.torch import load_file, save_file

    tensors = load_file(str(p))
    good = json.loads(__import__("safetensors").safe_open(str(p), "pt").metadata()["clarity_gym.team_net"])

    def crafted(**change):
        h = {**good, **change}
        q = tmp_path / "crafted.safetensors"
        save_file(tensors, str(q), metadata={"clarity_gym.team_net": json.dumps(h)})
        return q

    for change, word in (({"sizes": {**good["sizes"], "width": 10**7}}, "width"),
                         ({"sizes": {**good["sizes"], "residual": 1}}, "base"),
                         ({"sizes": {**good["sizes"], "residual": 1}, "base": "ppo:evil.zip"}, "zip"),
                         ({"sizes": {**good["sizes"], "residual": 1}, "base": "team-lloyd,trust=1"}, "trust"),
                         ({"sizes": {**good["sizes"], "token": 16}}, "weights"),
                         ({"version": 99}, "version")):
        with pytest.raises(ValueError, match=word):
            load_team_net(crafted(**change))
    with pytest.raises(ValueError, match="registered clarity_gym id"):
        make_policy(f"team-net:{crafted(env_id='os:system')}", env)
    with pytest.raises(ValueError, match="not a team-net file"):
        read_header(save_file(tensors, str(tmp_path / "plain.safetensors")) or tmp_path / "plain.safetensors")


# --------------------------------------------------------------------------------------- DAgger
def _settings(**kw):
    return DaggerSettings.from_dict({"rounds": 2, "n_envs": 2, "val_seeds": 2, "epochs": 1, "width": 32, "token": 8,
                                     "expert": "team-lloyd", **kw})


def test_dagger_writes_rounds_resumes_and_keeps_the_best(tmp_path):
    expert = make_policy("team-lloyd", gym.make(ENV))
    r = train_dagger(ENV, expert, tmp_path, _settings(), progress=False)
    assert r.rounds_done == 2 and not r.interrupted
    rec = json.loads((tmp_path / "dagger.json").read_text())
    assert [x["round"] for x in rec["rounds"]] == [0, 1]
    assert rec["rounds"][1]["samples"] == 2 * rec["rounds"][0]["samples"] == 2 * 2 * 100 * 4
    best = min(rec["rounds"], key=lambda x: x["val_mean_deficit"])
    assert read_header(tmp_path / "model.safetensors")["extra"]["round"] == best["round"]
    r2 = train_dagger(ENV, expert, tmp_path, _settings(rounds=3), resume=True, progress=False)
    assert r2.rounds_done == 3 and len(list((tmp_path / "data").glob("round_*.npz"))) == 3
    with pytest.raises(ValueError, match="resume needs the same"):
        train_dagger(ENV, expert, tmp_path, _settings(rounds=3, epochs=2), resume=True, progress=False)
    (tmp_path / "data" / "round_1.npz").unlink()
    with pytest.raises(ValueError, match="round_1.npz"):
        train_dagger(ENV, expert, tmp_path, _settings(rounds=4), resume=True, progress=False)
    (tmp_path / "dagger.json").write_text("[1, 2")
    with pytest.raises(ValueError, match="not a JSON record"):
        train_dagger(ENV, expert, tmp_path, _settings(rounds=4), resume=True, progress=False)


@pytest.mark.parametrize("choices", [0, 10])
def test_residual_and_choosing_nets_start_as_their_base(tmp_path, choices):
    env = gym.make(ENV)
    lloyd = make_policy("team-lloyd", env)
    train_dagger(ENV, lloyd, tmp_path, _settings(rounds=1, base="team-lloyd", choices=choices), base=lloyd, progress=False)
    venv, obs = _obs(3, seed=7)
    a, _ = make_policy(f"team-net:{tmp_path / 'model.safetensors'}", venv).act(obs, {"goal": np.full((3, 4), -1)})
    b, _ = make_policy("team-lloyd", venv).act(obs, {"goal": np.full((3, 4), -1)})
    np.testing.assert_allclose(a, b, atol=1e-6)  # the expert is its base: nothing to correct


def test_choosing_net_flies_the_candidate_it_scores_best():
    import torch

    from clarity_gym.team_net import candidate_moves, heading_moves

    env, obs = _obs(2, seed=2)
    feats = TeamFeatures(env.unwrapped.config)
    f = feats(obs)
    f["base"] = np.full((8, 2), 0.3, np.float32)
    net = TeamNet(n_position=2, width=32, token=8, residual=1, choices=6)
    with torch.no_grad():
        net.head[-1].bias.copy_(torch.tensor([0, 0, 0, 5.0, 0, 0]))  # heading 2 of 4: (-1, 0)
    np.testing.assert_allclose(net_actions(net, f), np.tile([-1.0, 0.0], (8, 1)), atol=1e-6)
    cand = candidate_moves(f["base"], 6)
    assert cand.shape == (8, 6, 2) and np.all(cand[:, 0] == 0.3) and np.all(cand[:, -1] == 0)
    np.testing.assert_allclose(cand[0, 1:-1], heading_moves(4)[:-1], atol=1e-7)
    with pytest.raises(ValueError, match="choices"):
        DaggerSettings.from_dict({"choices": 10})  # needs a base


def test_dagger_records_the_experts_costs_and_checks_regret_weight(tmp_path):
    env = gym.make(ENV)
    lloyd = make_policy("team-lloyd", env)
    expert = make_policy("team-rollout:horizon=2,headings=8", env)
    kw = dict(rounds=1, base="team-lloyd", choices=10, regret_weight=1.0)
    train_dagger(ENV, expert, tmp_path / "a", _settings(**kw), base=lloyd, progress=False)
    with np.load(tmp_path / "a" / "data" / "round_0.npz") as z:
        assert z["costs"].shape == (2 * 100 * 4, 10) and np.all(np.isfinite(z["costs"]))
    with pytest.raises(ValueError, match="candidate_costs"):  # team-lloyd scores nothing
        train_dagger(ENV, lloyd, tmp_path / "b", _settings(**kw), base=lloyd, progress=False)
    with pytest.raises(ValueError, match="headings"):  # 6 headings + 2 is not the net's 10 choices
        train_dagger(ENV, make_policy("team-rollout:horizon=2,headings=6", env), tmp_path / "c", _settings(**kw),
                     base=lloyd, progress=False)
    with pytest.raises(ValueError, match="regret_weight"):
        DaggerSettings.from_dict({"regret_weight": 1.0})  # a choosing net's option
    with pytest.raises(ValueError, match="regret_weight"):
        DaggerSettings.from_dict({"regret_weight": -1, "base": "team-lloyd", "choices": 10})


def test_the_packaged_dagger_table_fits_its_expert():
    """hyperparams.toml's [dagger] table loads, and its expert scores as many candidates as the net chooses
    among (what ``regret_weight`` needs)."""
    from clarity_gym.imitation import load_dagger_settings

    s = load_dagger_settings(ENV)
    env, obs = _obs(2, seed=6)
    expert = make_policy(s.expert, env)
    if s.regret_weight:
        expert.act(obs, expert.initial_state(2))
        assert expert.candidate_costs.shape[-1] == s.choices


@pytest.mark.parametrize("weight, wanted", [(0.0, 0), (30.0, 3)])
def test_regret_weight_steers_the_choice_to_the_experts_cheapest(weight, wanted):
    """The expert's move is candidate 0 but its scores make candidate 3 far cheaper: cross-entropy alone
    learns 0, enough weight on the expected regret learns 3."""
    import torch

    import clarity_gym.imitation as im

    env, obs = _obs(2, seed=4)
    f = TeamFeatures(env.unwrapped.config)(obs)
    M = len(f["position"])
    rows = {k: np.repeat(v, 32, axis=0) for k, v in f.items()}
    rows["base"] = np.full((32 * M, 2), 0.2, np.float32)
    rows["action"] = rows["base"].copy()  # the expert flew candidate 0
    costs = np.ones((32 * M, 10), np.float32)
    costs[:, 0], costs[:, 3] = 1.01, 0.0
    rows["costs"] = costs
    torch.manual_seed(0)
    net = TeamNet(n_position=2, width=32, token=8, residual=1, choices=10)
    settings = _settings(base="team-lloyd", choices=10, regret_weight=weight, epochs=30, batch_size=64,
                         learning_rate=3e-3)
    im._fit(net, torch.optim.Adam(net.parameters(), lr=3e-3), [rows], settings, np.random.default_rng(0))
    net.eval()
    with torch.no_grad():
        picks = net(*(torch.as_tensor(f[k]) if k != "base" else torch.as_tensor(rows["base"][:M])
                      for k in ("glob", "local", "position", "others", "mask", "base"))).argmax(1)
    assert np.all(picks.numpy() == wanted)


def test_dagger_stopped_keeps_the_finished_rounds(tmp_path, monkeypatch):
    import clarity_gym.imitation as im

    calls = {"n": 0}
    real = im._fit

    def fit_then_stop(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(im, "_fit", fit_then_stop)
    r = train_dagger(ENV, make_policy("team-lloyd", gym.make(ENV)), tmp_path, _settings(), progress=False)
    assert r.interrupted and r.rounds_done == 1 and (tmp_path / "checkpoints" / "round_0.safetensors").is_file()
    assert not (tmp_path / "checkpoints" / "round_1.safetensors").exists()


@pytest.mark.parametrize("args, word", [
    (["--steps", "5"], "--steps"),
    (["--set", "rounds=0"], "rounds"),
    (["--set", "beta0=2"], "beta0"),
    (["--set", "expert=team-rollout:horizon=0"], "horizon"),
    (["--env", "ClarityCoverageDecay-v0"], "team env"),
    (["--set", "expert=team-lloyd"], "candidate_costs"),  # the table's regret_weight needs a scoring expert
    (["--set", "expert=team-rollout:headings=6"], "headings"),  # 6 + 2 candidates, the net chooses among 10
])
def test_train_dagger_command_line_errors(tmp_path, args, word):
    cmd = [sys.executable, "-m", "clarity_gym", "train", "--algo", "dagger", "--env", ENV, "--out", str(tmp_path / "o"), *args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and word in lines[0]
    assert not (tmp_path / "o").exists()


def test_committed_team_net_beats_lloyd_on_test_seeds():
    """docs/teams.md: the committed net is below Lloyd on the test split (here its first 16 seeds)."""
    model = "agents/models/team_net_decay.safetensors"
    score = {}
    for spec in ("team-lloyd", f"team-net:{model}"):
        env = gym.make_vec(ENV, num_envs=16)
        pol = make_policy(spec, env)
        obs, _ = env.reset(seed=0)
        st, total = pol.initial_state(16), np.zeros(16)
        for _ in range(100):
            a, st = pol.act(obs, st)
            obs, _, _, _, info = env.step(a)
            total += info["mean_deficit"]
        score[spec] = total.mean() / 100
    assert score[f"team-net:{model}"] < 0.95 * score["team-lloyd"]


def test_an_expert_checked_by_the_caller_is_not_probed_again(tmp_path, monkeypatch):
    """The command checks the expert before its other checks and passes ``expert_checked=True``: one probe."""
    import clarity_gym.imitation as imitation

    calls = []
    monkeypatch.setattr(imitation, "check_expert", lambda *a, **k: calls.append(a))
    lloyd = make_policy("team-lloyd", gym.make(ENV))
    train_dagger(ENV, lloyd, tmp_path / "a", _settings(rounds=1), progress=False, expert_checked=True)
    assert calls == []
    train_dagger(ENV, lloyd, tmp_path / "b", _settings(rounds=1), progress=False)
    assert len(calls) == 1


def test_a_resumed_run_goes_on_exactly_as_an_uninterrupted_one(tmp_path):
    """Each round keeps the optimiser's and the generator's state: 1 round then --resume to 3 gives the
    networks, losses and scores of 3 rounds at once, bitwise; a bad trainer file is a ValueError naming it."""
    from safetensors.torch import load_file

    expert = make_policy("team-lloyd", gym.make(ENV))
    kw = dict(beta0=0.5)  # rounds 1 and 2 mix the net's moves in, drawn from the generator
    whole = train_dagger(ENV, expert, tmp_path / "whole", _settings(rounds=3, **kw), progress=False)
    train_dagger(ENV, expert, tmp_path / "parts", _settings(rounds=1, **kw), progress=False)
    parts = train_dagger(ENV, expert, tmp_path / "parts", _settings(rounds=3, **kw), resume=True, progress=False)
    for a, b in zip(whole.history, parts.history):
        assert {k: v for k, v in a.items() if not k.endswith("cpu_s")} == {k: v for k, v in b.items() if not k.endswith("cpu_s")}
    for r in range(3):
        wa = load_file(str(tmp_path / "whole" / "checkpoints" / f"round_{r}.safetensors"))
        wb = load_file(str(tmp_path / "parts" / "checkpoints" / f"round_{r}.safetensors"))
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    trainer = tmp_path / "parts" / "checkpoints" / "round_2.trainer.safetensors"
    trainer.write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match="trainer"):
        train_dagger(ENV, expert, tmp_path / "parts", _settings(rounds=4, **kw), resume=True, progress=False)
    trainer.write_bytes(bytes(50_000_000))  # larger than any state of this net: refused before it is read
    with pytest.raises(ValueError, match="exceed"):
        train_dagger(ENV, expert, tmp_path / "parts", _settings(rounds=4, **kw), resume=True, progress=False)
