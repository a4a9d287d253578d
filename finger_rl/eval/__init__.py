"""The eval layer: rollouts and what is measured and shown of them.

- evaluate.py: deterministic rollouts, the paper's metrics and the report
- robustness.py: the robustness table; figures.py: the paper's figures
- replay.py, meshcat_server.py, meshcat_local.py: meshcat HTML replays and their local server
- hand_evaluate.py, hand_replay.py: the same for the hand
"""
