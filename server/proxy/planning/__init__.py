"""What the proxy makes of a statement before either backend runs it: the optimizer's rewrite and arms
(`rewriter`), cached and budgeted, with the guard's pick (`interceptor`), EXPLAIN of what would run
(`explain`), and the cheap text checks that run on every statement (`statement_text`).
"""
