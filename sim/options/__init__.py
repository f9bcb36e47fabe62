"""Options from demonstrations (thesis ch. 2): the Four Rooms task, Deep Discovery of Options, DQN with options.

`fourrooms` is the task and its value-iteration supervisor, `ddo` the Expectation-Gradient fit of an
Abstract-HMM of options, `hierarchy` runs fitted options in an environment, and `dqn_options` is DQN over
atomic actions augmented by options with SMDP targets.
"""
