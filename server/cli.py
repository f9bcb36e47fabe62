"""The `rlqopt` command line: one typer app, with one module per command group.

Workload and benchmark commands are the harness's front door, so this module
(and only this one in `server/`) may import `workloads`, lazily, inside commands.
"""

from __future__ import annotations

import typer

from rlqopt.server.commands import bench, clean, learn, proxy, query, serve, sim, sim_options, user_workloads, workload

app = typer.Typer(
    help="rlqopt: a learned join-order optimizer and AlphaClean data cleaning for PostgreSQL and DuckDB.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)
app.command("query")(query.query)
app.command("proxy")(proxy.proxy)
app.command("serve")(serve.serve)
app.command("worker")(serve.worker)
app.command("migrate")(serve.migrate)
app.command("train")(learn.train)
app.command("plan")(learn.plan)
app.command("clean")(clean.clean)
workload.app.command("import")(user_workloads.import_workload)
workload.app.command("list")(user_workloads.list_workloads)
workload.app.command("show")(user_workloads.show_workload)
workload.app.command("delete")(user_workloads.delete_workload)
app.add_typer(workload.app, name="workload")
app.add_typer(bench.app, name="bench")
sim.app.command("ddo")(sim_options.ddo)
sim.app.command("swirl")(sim_options.swirl)
app.add_typer(sim.app, name="sim")


if __name__ == "__main__":
    app()
