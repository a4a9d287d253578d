"""The sim layer: the finger's and the hand's dynamics and the 1 ms control step.

- dynamics.py: one finger in Pinocchio (ABA, CRBA, RNEA, fingertip), the control step
- batched.py: N fingers in one step; native_step.py (+ native_step.cpp): that step in C++
- integrators.py: the integrators
- equations.py: the chain's closed-form equations, written once; chain.py (ChainBatch) and
  lagrange.py (the Euler-Lagrange reference, BatchedChain) evaluate them
- variations.py: a finger that is not quite the model (the dynamics apply its factors)
- hand_dynamics.py: the whole hand as one Pinocchio tree, single and batched
"""
