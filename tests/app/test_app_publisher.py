"""The latest-wins publisher: rate limit, newest item always delivered, offering never waits."""

from __future__ import annotations

import threading
import time

from workbench.app.publisher import LatestPublisher


def test_rate_limit_and_latest_item_delivered():
    got: list[int] = []
    pub = LatestPublisher(got.append, max_rate_hz=50.0)
    try:
        t0 = time.monotonic()
        i = 0
        while time.monotonic() - t0 < 0.5:
            pub.offer(i)
            i += 1
            time.sleep(0.0005)
        assert pub.flush(2.0)
        elapsed = time.monotonic() - t0
        assert got[-1] == i - 1  # the newest item reached the view
        assert got == sorted(got)  # never an older one after a newer one
        assert len(got) <= 50.0 * elapsed + 2
        assert pub.replaced == i - len(got)
    finally:
        pub.close()


def test_offer_does_not_wait_for_a_slow_push():
    release = threading.Event()
    got: list[int] = []

    def slow(x: int) -> None:
        release.wait(2.0)
        got.append(x)

    pub = LatestPublisher(slow, max_rate_hz=1000.0)
    try:
        pub.offer(0)
        time.sleep(0.05)  # the push of 0 is now blocked
        t = time.monotonic()
        for k in range(1, 1000):
            pub.offer(k)
        assert time.monotonic() - t < 0.5
        release.set()
        assert pub.flush(2.0)
        assert got == [0, 999]
    finally:
        pub.close()


def test_failing_push_does_not_stop_publishing():
    got: list[int] = []

    def push(x: int) -> None:
        if x == 0:
            raise RuntimeError("boom")
        got.append(x)

    pub = LatestPublisher(push, max_rate_hz=1000.0)
    try:
        pub.offer(0)
        assert pub.flush(2.0)
        pub.offer(1)
        assert pub.flush(2.0)
        assert got == [1]
    finally:
        pub.close()
