"""The serving guard (`policy`: which arm runs, by measured latency) and the recorder that persists its
statistics and the captured executions to the workload store (`recorder`).
"""
