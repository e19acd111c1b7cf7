"""Child process for the signal tests: ``vinjector serve`` on a virtual bus in the main
thread, an ECU in a thread of the same process with commands pending when the signal
comes. Prints READY once the commands are sent, then a JSON line at the end."""

import json
import sys
import threading
import time

from vinjector.cli import main
from vinjector.testing import EcuClient

channel = sys.argv[1]
out: dict = {}


def ecu_side() -> None:
    with EcuClient(interface="virtual", channel=channel) as ecu:
        ecu.await_status(timeout=30)
        ecu.send_engine_state(800)
        time.sleep(0.02)
        handles = [ecu.send_command(1 + i % 4, "MAIN", 800, start_delay_us=900_000)
                   for i in range(8)]
        time.sleep(0.05)
        print("READY", flush=True)
        results = []
        for h in handles:
            try:
                results.append(ecu.await_result(h, timeout=10).status.name)
            except TimeoutError:
                results.append("LOST")
        out["statuses"] = results
        out["extra"] = len(ecu.results) - len(handles)


thread = threading.Thread(target=ecu_side)
thread.start()
rc = main(["serve", "--interface", "virtual", "--channel", channel, "--timing", "realtime"])
thread.join(15)
print(json.dumps({"rc": rc, **out}), flush=True)
