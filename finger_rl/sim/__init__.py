"""The sim layer: the finger's and the hand's dynamics and the 1 ms control step.

- dynamics.py: one finger in Pinocchio (ABA, CRBA, RNEA, fingertip), the control step
- batched.py: N fingers in one step; native_step.py (+ native_step.cpp): that step in C++
- integrators.py: the integrators; lagrange.py: the paper's equations in closed form
- variations.py: a finger that is not quite the model (the dynamics apply its factors)
- hand_dynamics.py: the whole hand as one Pinocchio tree, single and batched
"""
