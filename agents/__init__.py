"""Policies for clarity_gym envs: the paper's baselines and RL agents, behind one contract
(:class:`agents.base.Policy`, SB3's ``predict``) and one registry (:func:`agents.make_policy`)."""

from .base import POLICIES, Policy, make_policy, policy_factories, register_policy

# Coverage baselines (paper Fig. 2): controllers A, B, C.
register_policy("greedy", "agents.greedy:make_greedy")
register_policy("ergodic-uniform", "agents.ergodic:make_ergodic_uniform")
register_policy("ergodic-clarity", "agents.ergodic:make_ergodic_clarity")
# Landing (paper Fig. 4): nominal controller and the clarity HOCBF-QP safety filter on it.
register_policy("landing-nominal", "agents.cbf:make_nominal")
register_policy("cbf-qp", "agents.cbf:make_cbf_qp")
# Perceivability (paper Fig. 3): the HJB-optimal controller from the oracle's value function.
register_policy("hjb", "agents.hjb:make_hjb")  # "hjb", "hjb:beam=1000", "hjb:lookahead=3"
register_policy("fly-and-stay", "agents.heuristics:make_fly_and_stay")  # heuristic: fly to the square and stay
# Persistent monitoring on a battery (ClarityPersistent-v0): any policy behind the energy-return filter.
register_policy("energy-return", "agents.energy:make_energy_return")  # "energy-return:nominal=ergodic-clarity"
register_policy("periodic-return", "agents.persistent:make_periodic_return")  # "periodic-return:period=60,nominal=greedy"
register_policy("dwell-and-move", "agents.persistent:make_dwell_and_move")  # Fig. 1's T* per cell, behind energy-return
register_policy("station-scheduler", "agents.persistent:make_station_scheduler")  # a team: least slack charges next
# Robot teams (ClarityCoverageTeam-v0, ...; agents/team.py): multi-agent ergodic, greedy with assignment, Lloyd.
register_policy("team-ergodic-uniform", "agents.team:make_team_ergodic_uniform")
register_policy("team-ergodic-clarity", "agents.team:make_team_ergodic_clarity")
register_policy("team-greedy", "agents.team:make_team_greedy")
register_policy("team-lloyd", "agents.team:make_team_lloyd")
register_policy("team-rollout", "agents.team_plan:make_team_rollout")  # centralised planner: multi-agent rollout on Lloyd
register_policy("team-net", "agents.team_net:make_team_net")  # "team-net:PATH": the shared robot net (DAgger on team-rollout)
register_policy("team-ppo", "agents.team_rl:make_team_ppo")  # "team-ppo:PATH": one policy shared by the robots
register_policy("team-sac", "agents.team_rl:make_team_sac")
# RL agents: saved Stable-Baselines3 models ("ppo:PATH", "sac:PATH"; agents/sb3_agent.py).
register_policy("ppo", "agents.sb3_agent:make_ppo")
register_policy("sac", "agents.sb3_agent:make_sac")

__all__ = ["POLICIES", "Policy", "make_policy", "policy_factories", "register_policy"]
