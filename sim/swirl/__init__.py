"""Sub-task rewards from demonstrations (thesis ch. 3): TSC segments demonstrations at transition states,
SWIRL learns one quadratic reward per segment and Q-learns over the state lifted by the segment reached.
`parking` and `acrobot` are the two tasks of §3.3, and `baselines` their Q-learning and cloning baselines.
"""
