"""A text progress bar on stderr: items done, rate, time left.

On a terminal the bar redraws one line in place; elsewhere (a log file, a
pipe) each update is its own line, so a log shows how a long run went.
"""
from __future__ import annotations

import sys
import time


def format_seconds(seconds: float) -> str:
  """`h:mm:ss` (or `m:ss` under an hour); `--:--` when unknown."""
  if seconds is None or not seconds == seconds or seconds == float("inf"):
    return "--:--"
  seconds = int(round(max(seconds, 0.0)))
  h, rest = divmod(seconds, 3600)
  m, s = divmod(rest, 60)
  return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
  """Counts finished items against a total and draws a bar.

  The rate counts only the items finished by this run (a resumed run starts
  with `done` > 0 and those do not count towards the rate).

  Args:
    total: items in the whole job.
    done: items already finished before this run.
    label: text in front of the bar.
    stream: where to draw (default `sys.stderr`); None draws nothing.
    width: characters of the bar itself.
    clock: a function returning seconds (for tests).
  """

  def __init__(self, total: int, *, done: int = 0, label: str = "",
               stream=sys.stderr, width: int = 24, clock=time.perf_counter):
    if total < 0 or done < 0 or done > total:
      raise ValueError(f"progress: need 0 <= done <= total, got done {done}, "
                       f"total {total}")
    self.total, self.done, self.label = total, done, label
    self.stream, self.width, self.clock = stream, width, clock
    self._start_done = done
    self._start = clock()
    self._tty = bool(stream is not None and getattr(stream, "isatty", None)
                     and stream.isatty())

  @property
  def elapsed_s(self) -> float:
    return self.clock() - self._start

  def rate(self) -> float:
    """Items per second finished by this run (0 before the first)."""
    elapsed = self.elapsed_s
    new = self.done - self._start_done
    return new / elapsed if new > 0 and elapsed > 0 else 0.0

  def seconds_left(self) -> float:
    rate = self.rate()
    return (self.total - self.done) / rate if rate > 0 else float("inf")

  def line(self) -> str:
    """The bar as text, e.g. `sweep  12/48 [######------------------]  25%
    3.1/s  0:04 elapsed  0:12 left`."""
    frac = self.done / self.total if self.total else 1.0
    filled = int(round(frac * self.width))
    bar = "#" * filled + "-" * (self.width - filled)
    rate = self.rate()
    left = 0.0 if self.done >= self.total else self.seconds_left()
    return (f"{self.label + ' ' if self.label else ''}{self.done}/{self.total} "
            f"[{bar}] {100 * frac:3.0f}%  {rate:.2f}/s  "
            f"{format_seconds(self.elapsed_s)} elapsed  "
            f"{format_seconds(left)} left")

  def draw(self):
    if self.stream is None:
      return
    end = "" if self._tty else "\n"
    self.stream.write(("\r" if self._tty else "") + self.line() + end)
    self.stream.flush()

  def update(self, n: int = 1):
    """Marks `n` more items finished and redraws."""
    self.done = min(self.total, self.done + n)
    self.draw()

  def close(self):
    """Ends the in-place line on a terminal."""
    if self.stream is not None and self._tty:
      self.stream.write("\n")
      self.stream.flush()
