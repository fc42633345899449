"""Drive the official Crazyflie client (cfclient) against `lander-hil sim`, as a person would click.

Run it with cfclient's own interpreter (a separate venv, so cfclient's dependencies never touch the
project's pinned cflib), under a display (Xvfb is enough), with `lander-hil sim` running on its
default port 19850:

    python3 -m venv /work/venvs/cfclient && /work/venvs/cfclient/bin/pip install cfclient==2026.8.1
    lander-hil sim --flight spl &
    xvfb-run -s "-screen 0 1600x1000x24" /work/venvs/cfclient/bin/python tools/cfclient_check.py --out /tmp/cfclient

It scans (cfclient probes UDP 19850-19859 on 127.0.0.1, or $SCAN_ADDRESS), connects to the first
udp:// Crazyflie found, opens every tab cfclient ships, arms, takes off with command-based flight,
lands, and writes a screenshot per tab into --out.  It prints one line per step and every
traceback cfclient raised (Qt slots, threads), and exits 1 if there was one or a step failed.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
import traceback
from pathlib import Path

PROBLEMS: list[str] = []


def _hook(kind: str):
    def hook(*args):  # noqa: ANN002, ANN202
        if kind == "thread":
            a = args[0]
            text = "".join(traceback.format_exception(a.exc_type, a.exc_value, a.exc_traceback))
        else:
            text = "".join(traceback.format_exception(*args))
        PROBLEMS.append(f"{kind}: {text}")
        print(f"TRACEBACK ({kind}):\n{text}", flush=True)
    return hook


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("cfclient-shots"))
    parser.add_argument("--fly", action="store_true", help="also arm, take off and land")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    sys.excepthook = _hook("qt")
    threading.excepthook = _hook("thread")

    import cfclient
    import cfclient.ui.pluginhelper  # noqa: F401
    from PyQt6.QtCore import QTimer
    from PyQt6.QtWidgets import QApplication

    app = QApplication(sys.argv)
    app.setStyle("Fusion")
    from cfclient.ui.main import MainUI, UIState
    from cfclient.utils.ui import UiUtils

    win = MainUI()
    app.setFont(UiUtils.FONT)
    win.resize(1500, 950)
    win.show()
    win.set_default_theme()
    t0 = time.monotonic()

    def say(line: str) -> None:
        print(f"[{time.monotonic() - t0:6.1f} s] {line}", flush=True)

    def shot(name: str) -> None:
        path = args.out / f"{name}.png"
        win.grab().save(str(path))
        say(f"screenshot {path}")

    def wait_for(pred, what: str, timeout_s: float, then) -> None:  # noqa: ANN001
        start = time.monotonic()

        def poll() -> None:
            if pred():
                say(what)
                then()
            elif time.monotonic() - start > timeout_s:
                PROBLEMS.append(f"timed out waiting: {what}")
                say(f"TIMEOUT: {what}")
                finish()
            else:
                QTimer.singleShot(200, poll)
        poll()

    def scan() -> None:
        say("scan")
        win.scanButton.click()
        wait_for(lambda: any(win.interfaceCombo.itemText(i).startswith("udp://")
                             for i in range(win.interfaceCombo.count())) and win.uiState != UIState.SCANNING,
                 "scan found a udp:// Crazyflie", 30, connect)

    def connect() -> None:
        for i in range(win.interfaceCombo.count()):
            if win.interfaceCombo.itemText(i).startswith("udp://"):
                win.interfaceCombo.setCurrentIndex(i)
                break
        say(f"connect to {win.interfaceCombo.currentText()}")
        win.connectButton.click()
        wait_for(lambda: win.uiState == UIState.CONNECTED and win.cf.param.is_updated,
                 "connected, parameters read", 60, lambda: QTimer.singleShot(1500, tabs))

    def tabs() -> None:
        names = list(win.loaded_tab_toolboxes)
        say(f"tabs: {', '.join(names)}")
        for name in names:
            win._tab_toolbox_show_as_tab(win.loaded_tab_toolboxes[name])
        queue = list(names)

        def next_tab() -> None:
            if not queue:
                QTimer.singleShot(300, fly if args.fly else finish)
                return
            name = queue.pop(0)
            tab = win.loaded_tab_toolboxes[name]
            win.tab_widget.setCurrentWidget(tab)
            if name == "Parameters":         # show values and defaults of one group
                model = tab.paramTree.model()
                for row in range(model.rowCount()):
                    if model.index(row, 0).data() == "posCtlPid":
                        tab.paramTree.expand(model.index(row, 0))
            QTimer.singleShot(1200, lambda: (shot("tab-" + name.replace(" ", "_").lower()), next_tab()))
        next_tab()

    sent: dict[str, int] = {}

    def count(obj, name: str) -> None:  # noqa: ANN001
        real = getattr(obj, name)

        def wrapper(*a, **k):  # noqa: ANN002, ANN003, ANN202
            sent[name] = sent.get(name, 0) + 1
            return real(*a, **k)
        setattr(obj, name, wrapper)

    for name in ("send_setpoint", "send_notify_setpoint_stop", "send_hover_setpoint", "send_zdistance_setpoint",
                 "send_velocity_world_setpoint"):
        count(win.cf.commander, name)
    for name in ("takeoff", "land", "go_to"):
        count(win.cf.high_level_commander, name)

    def fly() -> None:
        say(f"setpoints cfclient sent so far: {sent or 'none'}")
        flight = win.loaded_tab_toolboxes["Flight Control"]
        win.tab_widget.setCurrentWidget(flight)
        say(f"arm button: '{flight.armButton.text()}', enabled {flight.armButton.isEnabled()}; "
            f"command-based flight enabled {flight.commanderBox.isEnabled()}")
        if flight.armButton.isEnabled() and flight.armButton.text() == "Arm":
            flight.armButton.click()
        wait_for(lambda: flight._is_armed(), "armed", 10, takeoff)

    def takeoff() -> None:
        flight = win.loaded_tab_toolboxes["Flight Control"]
        if not flight.commanderBox.isEnabled():
            PROBLEMS.append("command-based flight is disabled")
            finish()
            return
        say("take off")
        flight.commanderTakeOffButton.click()
        wait_for(lambda: flight._is_flying(), "flying", 15, lambda: QTimer.singleShot(4000, land))

    def land() -> None:
        flight = win.loaded_tab_toolboxes["Flight Control"]
        shot("flying")
        say("land")
        flight.commanderLandButton.click()
        wait_for(lambda: not flight._is_flying(), "landed", 20, finish)

    def finish() -> None:
        say(f"commands cfclient sent: {sent or 'none'}")
        shot("final")
        if win.uiState == UIState.CONNECTED:
            win.cf.close_link()
        QTimer.singleShot(1000, app.quit)

    QTimer.singleShot(1500, scan)
    QTimer.singleShot(180_000, lambda: (PROBLEMS.append("overall timeout"), finish()))
    app.exec()
    print(f"{len(PROBLEMS)} problem(s)", flush=True)
    for p in PROBLEMS:
        print(p.splitlines()[0] if p else p)
    os._exit(1 if PROBLEMS else 0)


if __name__ == "__main__":
    sys.exit(main())
