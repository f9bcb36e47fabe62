"""The one training pipeline of the learned optimizer, called by `rlqopt train`, the training job and the bench.

`workload` holds what is trained on (a user's or a benchmark's queries, split into trained and held-out
ones), `pipeline` the phases from statistics to a saved model, `execution` the phases that run queries on
the engine (cardinality observations, latency fine-tuning, hint-set arms).
"""
