"""scripts/teacher_gradient_probe.py on a tiny TASRP run's initial policy: each term of
Eq. 36 reaches only the actor parts it should (L_aux the safety head and the encoder, never the
tracking head or the gate; lambda_c's term nothing while lambda_c is 0), and bad arguments
exit 2."""

from __future__ import annotations

from entrypoint import load_script

probe = load_script("teacher_gradient_probe")


def test_the_terms_reach_the_parts_eq36_routes_them_to():
    small = {"hidden_sizes": [16, 16], "total_env_steps": 8 * 24}
    [point] = probe.run(envs=8, iterations=1, every=1, train=small)  # the initial policy only
    assert point["iteration"] == 0 and point["lambda_c"] == 0.0
    for part in probe.PARTS:
        assert point[part]["cost_norm"] == 0.0  # lambda_c = 0 weighs the cost surrogate out
    assert point["tracking"]["aux_norm"] == 0.0
    assert point["gate"]["aux_norm"] == 0.0
    assert point["safety"]["aux_norm"] > 0.0
    assert point["encoder"]["aux_norm"] > 0.0
    assert point["tracking"]["reward_norm"] > 0.0
    assert point["safety"]["reward_norm"] > 0.0
    assert -1.0 <= point["safety"]["cos_aux_surrogates"] <= 1.0
    assert point["reward_advantage_std"] > 0.0


def test_bad_arguments_exit_2(capsys):
    assert probe.main(["--envs", "0"]) == 2
    assert "at least 1" in capsys.readouterr().err
