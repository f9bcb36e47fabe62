"""Interception of the client's Query, Parse, Bind and Execute: where a statement the optimizer decided
on is rewritten, run under its arm's settings, timed and reported.

Forcing the join order: a rewritten statement must be planned with
``join_collapse_limit=1`` (and ``from_collapse_limit=1``) without touching the client's
own settings. The proxy sends, on the client's session and in the same pipeline, a
helper statement that saves the current values into ``rlqopt.saved_*`` and sets both
limits to 1 with ``set_config(..., is_local => true)``, then the client's planning step
(Bind, where PostgreSQL plans), then a helper that puts the saved values back. Both are
transaction-local, so if anything in between fails, the transaction's rollback (the
implicit one in idle state, or the client's own) restores the values by itself. The
helpers' responses are swallowed, so the client sees exactly the original message flow.

Apart from the session's I/O loop because this is the proxy's policy on the wire, and the loop
only decides when it may run (the optimizer's answer is awaited there).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import time
from collections.abc import Callable
from dataclasses import replace

from rlqopt.optimizer.arms.hints import ARM_GUCS, Arm, Proposal
from rlqopt.server.proxy import wire
from rlqopt.server.proxy.planning import explain
from rlqopt.server.proxy.planning.interceptor import Decision
from rlqopt.server.proxy.planning.statement_text import is_candidate, session_switch
from rlqopt.server.proxy.postgres.state import OnDone, Pending
from rlqopt.server.proxy.postgres.tracking import PendingQueue
from rlqopt.server.proxy.wire import Frame, ProtocolViolation

log = logging.getLogger("rlqopt.proxy")

_PORTAL = "__rlqopt_portal"
_FORCE = "__rlqopt_force"
_RESTORE = "__rlqopt_restore"
# Every planner setting an arm may change, and the time limit a guarded try runs under: the force helper saves
# each and sets those given as parameters (NULL keeps the current value); the restore helper puts them back.
_GUCS = (*ARM_GUCS, "statement_timeout")
_FORCE_SQL = "SELECT " + ", ".join(
    [f"set_config('rlqopt.saved_{g}', current_setting('{g}'), true)" for g in _GUCS]
    + [f"set_config('{g}', coalesce(${k}::text, current_setting('{g}')), true)" for k, g in enumerate(_GUCS, 1)]
)
_RESTORE_SQL = "SELECT " + ", ".join(f"set_config('{g}', current_setting('rlqopt.saved_{g}'), true)" for g in _GUCS)

Finish = Callable[["Decision | None", list[bytes]], None]


class Interception(PendingQueue):
    def _wants(self, sql: str, *, allow_params: bool) -> bool:
        return (
            self._interceptor is not None
            and self.enabled
            and self.status != "E"
            and is_candidate(explain.explained(sql), allow_params=allow_params)
        )

    def _query_or_parse(self, frame: Frame, out: list[bytes]) -> tuple[str, bool, Finish] | None:
        """Handle a Query or Parse; when the optimizer must be asked first, return (sql, allow_params, finish)."""
        if frame.type == b"Q":
            self._metrics.queries += 1
            self._forced.pop("", None)  # a simple Query destroys the unnamed statement
            try:
                sql = wire.query_text(frame.body)
            except ProtocolViolation:
                self._send(out, frame.raw, b"Q")  # let the server word the rejection
                return None
            if b"rlqopt" in frame.body.lower():  # GUC names ignore case
                self._note_switch(sql)
            if not self._wants(sql, allow_params=False):
                self._send(out, frame.raw, b"Q")
                return None
            return sql, False, functools.partial(self._finish_query, frame)
        try:
            msg = wire.parse_parse(frame.body)
        except ProtocolViolation:
            self._send(out, frame.raw, b"P")
            return None
        if b"rlqopt" in frame.body.lower():  # GUC names ignore case
            self._note_switch(msg.sql)
        if not self._wants(msg.sql, allow_params=True):
            self._finish_parse(frame, msg, None, out)
            return None
        return msg.sql, True, functools.partial(self._finish_parse, frame, msg)

    def _finish_query(self, frame: Frame, decision: Decision | None, out: list[bytes]) -> None:
        if decision is None or not self._editable():
            self._send(out, frame.raw, b"Q")
            return
        assert self._interceptor is not None
        self._interceptor.started(decision)
        self._notify(decision)
        if decision.untouched:
            self._send(out, frame.raw, b"Q", on_done=self._timer(decision))
        else:
            self._simple_as_extended(decision, frame, out)

    def _timer(self, decision: Decision, start: float | None = None, params: list[str | None] | None = None) -> OnDone:
        """Report the statement's latency (from `start`, default now), rows and parameters to the interceptor when
        its answer is complete; an error leaves it unmeasured."""
        began = time.monotonic() if start is None else start
        rows_before = self._data_rows

        def done(code: str | None) -> bool:
            if code is None and self._interceptor is not None:
                self._interceptor.finished(
                    decision, time.monotonic() - began, rows=self._data_rows - rows_before, params=params
                )
            return False

        return done

    def _notify(self, decision: Decision) -> None:
        """An EXPLAIN's notice, due to the client just before the answers to what is sent next (tracking mode)."""
        for notice in explain.notices(decision):
            self._pending.append(Pending(b"N", notice=notice))

    def _editable(self) -> bool:
        if self._can_edit():
            return True
        self._metrics.fallback("client pipeline busy")
        log.warning("fallback: a rewrite arrived while the client's pipeline was busy; the original runs")
        return False

    def _finish_parse(self, frame: Frame, msg: wire.ParseMsg, decision: Decision | None, out: list[bytes]) -> None:
        previous = self._forced.get(msg.name)

        def revert() -> None:  # a failed Parse leaves the old statement (if any) in place
            if previous is None:
                self._forced.pop(msg.name, None)
            else:
                self._forced[msg.name] = previous

        if decision is None or not self._editable():
            self._forced.pop(msg.name, None)
            self._send(out, frame.raw, b"P", on_error=revert)
            return
        self._forced[msg.name] = decision
        self._notify(decision)
        sql = msg.sql if decision.untouched else decision.proposal.sql
        self._send(out, wire.parse(msg.name, sql, msg.param_oids), b"P", on_error=revert)

    def _on_client(self, frame: Frame, out: list[bytes]) -> bool:
        """Queue what to send upstream for one client message other than Query/Parse; True on Terminate."""
        kind = frame.type
        if kind == b"B":
            self._on_bind(frame, out)
        elif kind == b"E":
            self._metrics.queries += 1
            self._on_execute(frame, out)
        elif kind == b"C":
            with contextlib.suppress(ProtocolViolation):
                target, name = wire.parse_target(frame.body)
                if target == "S":
                    self._forced.pop(name, None)
            self._send(out, frame.raw, b"C")
        elif kind in (b"D", b"S"):
            self._send(out, frame.raw, kind)
        elif kind == b"F":
            self._send(out, frame.raw, b"Q")  # a FunctionCall is answered up to ReadyForQuery, like a Query
        elif kind == b"X":
            out.append(frame.raw)
            return True
        else:  # Flush, COPY data/done/fail, password messages: no answer of their own
            out.append(frame.raw)
        return False

    def _note_switch(self, sql: str) -> None:
        switch = session_switch(sql)
        if switch is not None:
            self.enabled = switch
            log.info("interception %s for a session on %s", "on" if switch else "off", self.database)

    def _on_bind(self, frame: Frame, out: list[bytes]) -> None:
        try:
            portal, statement = wire.bind_names(frame.body)
        except ProtocolViolation:
            portal, statement = "", None
        decision = self._forced.get(statement) if statement is not None else None
        if decision is None or not self._editable():
            self._send(out, frame.raw, b"B")
            return
        assert self._interceptor is not None
        self._interceptor.started(decision)
        self._portals[portal] = (decision, time.monotonic(), _text_params(frame.body))
        if decision.untouched or decision.explain is not None:  # an EXPLAIN plans at its Execute: `_on_execute`
            self._send(out, frame.raw, b"B")
            return
        self._helper(_FORCE, out, _force_params(decision.proposal, None))
        self._send(out, frame.raw, b"B")  # PostgreSQL plans at Bind, under the arm's settings
        self._helper(_RESTORE, out)

    def _on_execute(self, frame: Frame, out: list[bytes]) -> None:
        """An Execute of a portal bound from a decided statement is timed from its Bind to its completion."""
        try:
            portal, _ = wire.parse_execute(frame.body)
        except ProtocolViolation:
            portal = None
        explained = self._portals.get(portal) if portal is not None else None
        if portal is not None and explained is not None and explained[0].explain is not None:
            # EXPLAIN is a utility statement: PostgreSQL plans the explained statement when it runs, not at Bind.
            del self._portals[portal]
            if not explained[0].untouched and self._editable():
                self._helper(_FORCE, out, _force_params(explained[0].proposal, None))
                self._send(out, frame.raw, b"E")
                self._helper(_RESTORE, out)
                return
        bound = self._portals.pop(portal, None) if portal is not None and self._tracking else None
        if bound is None:
            self._send(out, frame.raw, b"E")
            return
        decision, start, params = bound
        self._send(out, frame.raw, b"E", on_done=self._timer(decision, start, params))

    def _simple_as_extended(self, decision: Decision, frame: Frame, out: list[bytes]) -> None:
        """Run a simple Query as its decided arm: Parse/Bind/Describe/Execute/Sync on the unnamed statement.

        The client sees RowDescription, DataRows, CommandComplete and ReadyForQuery, the
        same messages a simple Query yields; Parse/BindComplete and the helpers are swallowed.
        The arm's settings hold until the statement has run, as SET LOCAL would for a statement.

        A guarded try (a time limit set) is held back until its batch ends: if it ran out of time, the
        client's own Query (`frame`) runs instead and the client sees only that; the arm is banned.
        """
        limit = decision.timeout_s
        hold = limit is not None
        self._helper(_FORCE, out, _force_params(decision.proposal, limit))
        self._send(out, wire.parse("", decision.proposal.sql), b"P", relay=False)
        self._send(out, wire.bind("", ""), b"B", relay=False)
        self._send(out, wire.describe("P", ""), b"D", hold=hold)
        self._send(out, wire.execute(""), b"E", hold=hold)
        self._helper(_RESTORE, out)
        measured = self._timer(decision)

        def done(code: str | None) -> bool:
            assert self._interceptor is not None and measured is not None
            if code is None:
                return measured(None)
            if code != "57014" or not hold or self._held is None:
                return False  # the client's own error, or an answer already passed on: the client sees it
            self._interceptor.finished(decision, None)
            native = replace(decision, proposal=Proposal(Arm("native"), decision.original, ()))
            self._up.write(frame.raw)
            self._expect(b"Q", True, None, self._timer(native))
            return True

        if hold:
            self._held, self._held_bytes = [], 0
        self._send(out, wire.SYNC, b"S", on_done=done)

    def _helper(self, name: str, out: list[bytes], params: tuple[str | None, ...] = ()) -> None:
        if not self._helpers_ready:
            self._helpers_ready = True

            def not_ready() -> None:
                self._helpers_ready = False

            for helper, sql in ((_FORCE, _FORCE_SQL), (_RESTORE, _RESTORE_SQL)):
                # Close first: a helper left over from before a DEALLOCATE we could not attribute is harmless.
                self._send(out, wire.close("S", helper), b"C", relay=False, on_error=not_ready)
                self._send(out, wire.parse(helper, sql), b"P", relay=False, on_error=not_ready)
        self._send(out, wire.bind(_PORTAL, name, params), b"B", relay=False)
        self._send(out, wire.execute(_PORTAL), b"E", relay=False)
        self._send(out, wire.close("P", _PORTAL), b"C", relay=False)


def _force_params(proposal: Proposal, limit_s: float | None) -> tuple[str | None, ...]:
    """The force helper's parameters: the arm's value for each of `_GUCS`, None (keep the session's) for the rest."""
    settings = dict(proposal.settings)
    if limit_s is not None:
        settings["statement_timeout"] = str(max(1, int(limit_s * 1000)))
    return tuple(settings.get(g) for g in _GUCS)


def _text_params(bind_body: bytes) -> list[str | None] | None:
    """A Bind's parameter values when they are all text (what capture can write back into the statement), else None."""
    try:
        msg = wire.parse_bind(bind_body)
        if any(f != 0 for f in msg.param_formats):
            return None
        return [None if v is None else v.decode() for v in msg.params]
    except (ProtocolViolation, UnicodeDecodeError):
        return None
