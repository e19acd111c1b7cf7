"""``raw``: one frame spoilt on purpose (a DBC message with values out of range, a wrong
CRC or counter, cut short, remote, FD, extended; or any ID with hex data), and whether the
device answers it. An answered frame's reply can be referred to by its label."""

from __future__ import annotations

from dataclasses import dataclass, field

from vinjector.scenario import dbc as names
from vinjector.scenario.steps.base import ReplyExpect, Step, StepKind, fmt_ms, signals_text
from vinjector.scenario.steps.checks import COMMON_STEP_KEYS
from vinjector.tomlcheck import suggest as _suggest


@dataclass
class RawStep(Step):
    message: str | None = None  # encode this message's signals, then spoil it
    signals: dict[str, float] = field(default_factory=dict)
    frame_id: int | None = None
    data: bytes | None = None
    crc: str | int = "good"  # good | bad | int
    counter: str | int = "next"  # next | repeat | jump | int
    dlc: int | None = None
    extended: bool = False
    remote: bool = False
    fd: bool = False
    error_frame: bool = False
    expect: ReplyExpect = field(default_factory=ReplyExpect)
    kind = "raw"


def parse(chk, i, line, label, raw, path) -> RawStep:
    own = COMMON_STEP_KEYS + ("message", "id", "data", "crc", "counter", "dlc", "extended",
                              "remote", "fd", "error_frame", "expect")
    step = RawStep(i, line, label)
    if "message" in raw:
        name = chk.get(raw, path, "message", str)
        msg = chk.message(name, path + ("message",))
        step.message = name
        step.signals = chk.signals(raw, path, msg, own, check_range=False)
        for key in ("id", "data"):
            if key in raw:
                chk.mistake(path + (key,), f"`{key}` with `message`",
                            "give either `message` (+ signals) or `id` + `data`")
    else:
        chk.check_keys(raw, path, own, "a raw step without `message`")
        step.frame_id = chk.get(raw, path, "id", int, required=True)
        data = chk.get(raw, path, "data", str, "")
        try:
            step.data = bytes.fromhex(data.replace(":", " "))
        except ValueError:
            chk.mistake(path + ("data",), f"data {data!r} is not hex bytes",
                        '`data = "01 02 0a ff"`')
        for key in ("crc", "counter"):
            if key in raw:
                chk.mistake(path + (key,), f"`{key}` needs `message`",
                            "the counter and CRC are those of a DBC message")
    crc = chk.get(raw, path, "crc", (str, int), "good")
    if isinstance(crc, str) and crc not in ("good", "bad"):
        chk.mistake(path + ("crc",), f"unknown crc {crc!r}", 'expected "good", "bad" or a '
                    "byte value")
    elif isinstance(crc, int) and not 0 <= crc <= 255:
        chk.mistake(path + ("crc",), f"crc = {crc} is not a byte", "0 to 255")
    step.crc = crc
    counter = chk.get(raw, path, "counter", (str, int), "next")
    if isinstance(counter, str) and counter not in ("next", "repeat", "jump"):
        chk.mistake(path + ("counter",), f"unknown counter {counter!r}",
                    _suggest(counter, ["next", "repeat", "jump"]) + " (or an integer)")
    elif isinstance(counter, int) and not 0 <= counter <= 15:
        chk.mistake(path + ("counter",), f"counter = {counter} does not fit the 4-bit "
                    "alive counter", "0 to 15 (15 is never valid)")
    step.counter = counter
    dlc = chk.get(raw, path, "dlc", int, None)
    if dlc is not None and not 0 <= dlc <= 64:
        chk.mistake(path + ("dlc",), f"dlc {dlc} out of 0..64", "")
    step.dlc = dlc
    for key in ("extended", "remote", "fd", "error_frame"):
        setattr(step, key, chk.get(raw, path, key, bool, False))
    if step.frame_id is not None:
        top = 0x1FFFFFFF if step.extended else 0x7FF
        if not 0 <= step.frame_id <= top:
            chk.mistake(path + ("id",), f"id {step.frame_id} is not a CAN ID of "
                        f"{29 if step.extended else 11} bits (0 to {top:#x})",
                        "`extended = true` for 29-bit IDs")
    if step.data is not None and len(step.data) > (64 if step.fd else 8):
        chk.mistake(path + ("data",), f"{len(step.data)} data bytes do not fit a "
                    f"{'CAN FD' if step.fd else 'classic CAN'} frame",
                    "at most 8 bytes (64 with `fd = true`)")
    is_cmd = step.message == names.COMMAND or (
        step.frame_id is not None and step.frame_id == chk.command_id())
    expect = raw.get("expect", {})
    step.expect = chk.reply_expect(expect, path + ("expect",))
    if not isinstance(expect, dict) or "reply" not in expect:  # not a table: said already
        # By default a frame sent as a command is answered; anything else is not.
        step.expect.reply = bool(is_cmd) and not (step.remote or step.error_frame)
    if not step.expect.reply and step.expect.expectations:
        chk.mistake(path + ("expect",), "expectations on a reply to a frame that gets "
                    "none", "set `reply = true` in `expect` if a result should come")
    return step


def run(runner, step: RawStep) -> None:
    t = runner.clock.now_s()
    if step.expect.reply:
        p = runner.link.send_spoilt(step, True, step.label, runner.lost_after(step.signals))
        if p is None:
            raise RuntimeError(f"step {step.title}: the frame cannot be paired with a "
                               "reply (only frames on the command ID can)")
        runner.commands_sent += 1
        runner.progress.update()
        runner.wait([p])
        runner.replies[step.label] = p
        runner.check_replies(step, [p], step.expect, t_step=t)
    else:
        before = runner.link.results_count
        runner.link.send_spoilt(step, False, step.label, 0.0)
        runner.progress.update()
        window = step.expect.deadline_s if step.expect.deadline_s is not None else 0.1
        runner.clock.sleep(window)
        # Nothing else is outstanding between steps, so any result now is a reply.
        new = runner.link.results_since(before)
        detail = f"first: {signals_text(new[0].signals)}" if new else ""
        runner.add(step, f"no reply in {fmt_ms(window)}", "none",
                   f"{len(new)} results" if new else "none", not new, step.expect.line,
                   detail)
        del runner.link.unmatched[:]  # accounted for here


def _least_duration_s(step: RawStep, scenario) -> float:
    return step.expect.deadline_s if step.expect.deadline_s is not None else 0.1


KIND = StepKind(RawStep, parse, run, commands=lambda step: 1,
                least_duration_s=_least_duration_s, single_reply=lambda raw: True)
