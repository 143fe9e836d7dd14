"""The interactive console: a curses screen over ``ConsoleClient``.

Keys (shown on screen): Tab / a pick the watched actor; digits and '.' type a number;
'+' / '-' reward the watched actor's recent decisions with +number / -number (1 if none
typed) over the credit window ('[' / ']' change it); 'w' sets autonomy w to the typed
number (or asks for one; Enter sends); p pause, r resume, s stop the fleet; e / E lower /
raise the greedy probability (the thesis's epsilon) by 0.05, h / H the same for eta;
t policy test; q quits. Every error is shown on the message line; nothing raises.
"""

from __future__ import annotations

import curses
import time
from typing import Any

from fleet_wire.messages import MAX_WINDOW
from operator_console.client import ConsoleClient
from operator_console.commands import SAFE_NOTE, ConsoleError

STEP = 0.05
HELP = (
    "Tab:actor  0-9.:number  +/-:reward  [/]:window  w:autonomy  p/r/s:pause/resume/stop  "
    "e/E h/H:epsilon/eta  t:test  q:quit"
)


class ConsoleUI:
    """State and key handling of the terminal UI (drawing is in ``draw``)."""

    def __init__(self, client: ConsoleClient, watch: int | None = None):
        self.client, self.watch = client, watch
        self.buffer = ""  # the number being typed
        self.pending: str | None = None  # "w" while asking for autonomy
        self.window = 5
        self.message = "ready; " + SAFE_NOTE["feedback"]
        self.fleet: dict[str, list[int]] = {"learner": [], "actor": []}
        self._fleet_at = 0.0
        self.greedy_prob: float | None = None
        self.eta: float | None = None
        self._refused_seq = -1  # the learner's last refusal of ours already shown

    # -- keys ---------------------------------------------------------------------------------
    def key(self, ch: str) -> bool:
        """Handle one key; False means quit. Errors become the message line."""
        try:
            return self._key(ch)
        except ConsoleError as exc:
            self.message = f"error: {exc}"
        except Exception as exc:  # the UI must never crash on the operator
            self.message = f"error: {type(exc).__name__}: {exc}"
        self.buffer, self.pending = "", None
        return True

    def _number(self, default: float | None = None) -> str:
        text, self.buffer = self.buffer, ""
        if not text:
            if default is None:
                raise ConsoleError("type a number first")
            return str(default)
        return text

    def _key(self, ch: str) -> bool:
        c = self.client
        if ch == "q":
            return False
        if ch.isdigit() or ch == ".":
            self.buffer += ch
            self.message = f"number: {self.buffer}"
        elif ch in ("\n", "\r") and self.pending == "w":
            self.pending = None
            self._autonomy()
        elif ch in ("\x1b",):
            self.buffer, self.pending = "", None
            self.message = "cancelled"
        elif ch in ("\t", "a"):
            actors = self.fleet["actor"]
            if not actors:
                raise ConsoleError("no live actors to watch")
            i = actors.index(self.watch) + 1 if self.watch in actors else 0
            self.watch = actors[i % len(actors)]
            self.message = f"watching actor {self.watch}"
        elif ch in "+-":
            if self.watch is None:
                raise ConsoleError("pick an actor to watch first (Tab)")
            value = float(self._number(1.0)) * (1 if ch == "+" else -1)
            rec = c.reward(self.watch, value, self.window, wait=False)
            self.message = (
                f"reward {value:+g} to actor {self.watch} (window {self.window}) sent "
                f"#{rec['seq']}; {SAFE_NOTE['feedback']}"
            )
        elif ch == "[":
            self.window = max(1, self.window - 1)
            self.message = f"credit window {self.window} decisions"
        elif ch == "]":
            self.window = min(MAX_WINDOW, self.window + 1)
            self.message = f"credit window {self.window} decisions"
        elif ch == "w":
            if self.buffer:
                self._autonomy()
            else:
                self.pending = "w"
                self.message = "autonomy w = ? (type a number in [0, 1], Enter)"
        elif ch in "prs":
            name = {"p": "pause", "r": "resume", "s": "stop"}[ch]
            getattr(c, name)(wait=False)
            self.message = f"{name} sent"
        elif ch in "eE":
            self._nudge("greedy_prob", 0.8, ch == "E", "greedy_prob (epsilon)")
        elif ch in "hH":
            self._nudge("eta", 0.5, ch == "H", "eta")
        elif ch == "t":
            c.policy_test(wait=False)
            self.message = "policy test requested"
        return True

    def _autonomy(self) -> None:
        w = self._number()
        self.client.autonomy(w, wait=False)
        self.message = f"autonomy w -> {w} sent"

    def _current(self, name: str, default: float) -> float:
        """The setting as commanded here, else as the watched actor reports it."""
        mine = getattr(self, name)
        if mine is not None:
            return mine
        st = self.client.stats.get(f"actor/{self.watch}", {})
        v = st.get(name)
        return float(v) if isinstance(v, int | float) else default

    def _nudge(self, name: str, default: float, up: bool, label: str) -> None:
        """Move an exploration setting one STEP up or down (clipped to [0, 1]) and send it."""
        v = self._current(name, default) + (STEP if up else -STEP)
        v = round(min(1.0, max(0.0, v)), 4)
        self.client.explore(**{name: v}, wait=False)
        setattr(self, name, v)
        self.message = f"{label} -> {v:g} sent"

    # -- screen -------------------------------------------------------------------------------
    def refresh(self) -> None:
        self.client.poll()
        # Keys send without waiting; a refusal arrives with a later stats message.
        op = self.client.learner.get("operator") or {}
        mine = (op.get("refused") or {}).get(self.client.sender)
        if isinstance(mine, dict) and isinstance(mine.get("seq"), int):
            if mine["seq"] > self._refused_seq:
                self._refused_seq = mine["seq"]
                self.message = f"refused by the learner: {mine.get('text', mine.get('reason'))}"
        now = time.monotonic()
        if now - self._fleet_at > 1.0:
            self._fleet_at = now
            try:
                self.fleet = self.client.fleet(timeout=0.5)
            except Exception:
                self.fleet = {"learner": [], "actor": []}
            if self.watch is None and self.fleet["actor"]:
                self.watch = self.fleet["actor"][0]

    def lines(self) -> list[str]:
        st = self.client.learner
        op: dict[str, Any] = st.get("operator") or {}
        router = "connected" if self.client.has_router() else "LOST ROUTER"
        tps = st.get("transitions_per_s")
        test = op.get("policy_test") or {}
        gap = test.get("gap_to_greedy", st.get("test_gap_to_greedy"))
        out = [
            f"gpp console  run {self.client.keys.run}  router {router}  "
            f"learner {'up' if self.fleet['learner'] else 'ABSENT'}",
            f"version {st.get('version', '-')}  episodes {st.get('episodes', '-')}  "
            f"transitions/s {tps if tps is None else round(tps)}  worst lag "
            f"{st.get('worst_lag', '-')}",
            f"autonomy w {op.get('w', '-')}  paused {op.get('paused', '-')}  "
            f"last policy test vs greedy "
            f"{'-' if gap is None else f'{100 * gap:+.1f}%'}",
            f"human reward sent: {self.client.sent['rewards']} (sum "
            f"{self.client.sent['reward_sum']:+g}); learner accepted {op.get('accepted', {})} "
            f"rejected {op.get('rejected', {})}",
            "fleet:",
        ]
        for a in self.fleet["actor"]:
            s = self.client.stats.get(f"actor/{a}", {})
            mark = ">" if a == self.watch else " "
            out.append(
                f" {mark} actor {a}: paused {s.get('paused', '-')}  greedy_prob "
                f"{s.get('greedy_prob', '-')}  eta {s.get('eta', '-')}  lag {s.get('lag', '-')}"
            )
        out += [
            f"watching {self.watch}  window {self.window}  number [{self.buffer}]",
            f"> {self.message}",
            HELP,
        ]
        return out

    def draw(self, scr) -> None:
        scr.erase()
        h, w = scr.getmaxyx()
        for y, line in enumerate(self.lines()[: max(h - 1, 0)]):
            try:
                scr.addnstr(y, 0, line, max(w - 1, 1))
            except curses.error:
                pass
        scr.refresh()


def _main(scr, ui: ConsoleUI) -> None:
    try:
        curses.curs_set(0)
    except curses.error:  # some terminals cannot hide the cursor
        pass
    scr.timeout(100)
    while True:
        ui.refresh()
        ui.draw(scr)
        code = scr.getch()
        if code == -1:
            continue
        ch = "\t" if code == 9 else chr(code) if 0 <= code < 256 else ""
        if ch and not ui.key(ch):
            return


def run_tui(client: ConsoleClient, watch: int | None = None) -> int:
    """Run the UI until q; the client is closed on the way out."""
    ui = ConsoleUI(client, watch)
    try:
        curses.wrapper(_main, ui)
    finally:
        client.close()
    return 0
