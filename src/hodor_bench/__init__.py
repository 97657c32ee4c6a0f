"""The Franka Kitchen benchmark over the kitchen of `hodor_sim`: closed-loop evaluation of policies and
experts, the bench's profiles, its reports and statistics, and the encoder's diagnostics (slot invariance,
tracking against the simulator's masks, localisation of the furniture).

It drives the other packages (precompute, training, the kitchen); the kitchen itself imports nothing of
training or of this package, so recording and replaying demonstrations need neither.
"""
