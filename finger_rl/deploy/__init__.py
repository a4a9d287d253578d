"""On the prosthesis: the policy as dependency-free C, and a real-time 1 kHz control loop.

- network.py: the trained actor read as a list of dense layers (walked through policy.actor),
  with a numpy forward pass of exactly what the C computes, float32 or int8 weights;
- csource.py: the C99 header and source written from that, with the sizes and the
  Cortex-M7 estimate in the header;
- residual.py: a residual generalist's base (computed torque on the nominal chain at the input's
  size) in torch and in C, so that every export computes the policy's whole torque;
- ccontroller.py: a generalist's whole per-step controller in C (its network input built there,
  finger_controller_reset/step with a caller-owned state), written into the same export;
- cstep.py: that C step through ctypes, and held against the Python policy (recordings, checks);
- hwcsource.py, hwcpredicted.py, hwcstep.py: the same for a hardware policy
  (agents/hardware_policy.py): its whole step in C, told the scale, delay and lag (the default
  base's, and base computed-torque-predicted's from the same pieces), and that step through ctypes
  against the Python policy;
- cbuild.py: finding the C compiler, building the test harness and the shared library, and
  calling the C policy through ctypes;
- cexport.py: `finger-rl export --format c` (the export, its check, its CLI arguments);
- selector_link.py: the sEMG selector over UDP (LibEMG's OnlineEMGRegressor format, or plain
  "w_s,w_l" text): parsing, validation, counting the bad datagrams;
- backends.py: the policy on the fastest path that builds (C via ctypes, ONNX Runtime, torch);
- torque_sources.py: what the loop applies: the policy, the computed-torque reference, the safe hold;
- serve.py: `finger-rl serve`, the 1 kHz loop driving the simulated finger;
- servelog.py: reading that CSV back, and turning it into a meshcat replay.
"""
