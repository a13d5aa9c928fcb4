# Damped pseudo-inverse servo u = gain * J^+ e, for comparison with the MPC.
name: pinv
gain: 0.5
damping: 1.0e-3
