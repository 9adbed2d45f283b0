"""Step 1 starts once the mesh carries data: a real Mav greets, waits to hear every member, and
greets again for those who miss it (see geomav.runtime.greeting), in logical time."""

from __future__ import annotations

import pytest
from scripted import RUN, N, Swarm, small_world

from geomav.bus import keys
from geomav.bus.messages import Hello, decode_hello, encode
from geomav.errors import StartupTimeout
from geomav.runtime.greeting import again_s, start_after_s

pytestmark = pytest.mark.fast


def greetings(s: Swarm) -> list[list[int]]:
    """What the MAV's greetings said it missed, in order."""
    return [decode_hello(data).missing for _, key, data, _ in s.net.published if keys.is_hello(key)]


def test_a_mav_greets_once_it_sees_every_token_and_starts_once_it_heard_everyone(tmp_path):
    s = Swarm(small_world(), tmp_path)
    s.net.join(*range(1, N))
    for u in range(1, N - 1):
        s.greet(u)
    s.greet(N - 1, at=s.clock.monotonic() + 2.3)  # the last member's greeting takes a while
    s.mav.start()
    after = start_after_s(N, s.params)
    assert s.mav.time.ready_at == pytest.approx(s.clock.monotonic()) == pytest.approx(1000.0 + 2.3 + after)
    said = greetings(s)
    assert said[0] == [] and said[1:-1] and all(m == [N - 1] for m in said[1:-1])  # again, naming who it missed
    assert len(said) == 2 + int(2.3 // again_s(N, s.params))
    last = [decode_hello(data) for _, key, data, _ in s.net.published if keys.is_hello(key)][-1]
    assert last.missing == [] and last.heard_ns == s.clock.time_ns() - round(after * 1e9)  # it heard all then


def test_a_mav_that_hears_no_greeting_from_a_present_member_does_not_start(tmp_path):
    s = Swarm(small_world(), tmp_path, startup_timeout=5.0)
    s.net.join(*range(1, N))
    for u in range(1, N - 1):
        s.greet(u)
    with pytest.raises(StartupTimeout, match=f"1 of {N} agents present but not heard after 5 s: \\[{N - 1}\\]"):
        s.mav.start()
    assert s.mav.time.ready_at is None


def test_a_member_that_missed_this_mav_gets_its_greeting_again_at_most_every_so_often(tmp_path):
    s = Swarm(small_world(), tmp_path)
    s.start()
    before = len(greetings(s))
    s.greet(2, missing=[0])  # it never heard agent 0
    s.greet(3, missing=[0])  # another, at once
    s.greet(4, missing=[1])  # not agent 0's business
    s.net.put(keys.hello(RUN, 1), b"garbage", sender=1)
    s.net.put(keys.hello("other", 1), encode(s.hello(1, [0])), sender=1)
    s.mav.wait(lambda: False, s.clock.monotonic() + again_s(N, s.params) / 2)
    assert greetings(s)[before:] == [[]]  # once
    s.greet(2, missing=[0])
    s.mav.wait(lambda: False, s.clock.monotonic() + again_s(N, s.params))
    assert greetings(s)[before:] == [[]]  # not again so soon
    s.greet(2, missing=[0])
    s.mav.wait(lambda: False, s.clock.monotonic() + 0.01)
    assert greetings(s)[before:] == [[], []]


def test_the_mission_starts_a_margin_after_the_last_member_heard_every_member_for_all_alike(tmp_path):
    s = Swarm(small_world(), tmp_path)
    s.net.join(*range(1, N))
    start = s.clock.monotonic()
    for u in range(1, N - 1):
        s.greet(u)
    late = s.hello(N - 1, at=start + 1.0)  # it went a second in, and took longer than the margin to come
    after = start_after_s(N, s.params)
    s.net.put(keys.hello(RUN, N - 1), encode(late), at=start + 1.0 + after + 0.1, sender=N - 1)
    s.mav.start()
    # this MAV heard its last member then: the others, told so, wait for it as it waits for them
    assert s.mav.time.ready_at == pytest.approx(start + 1.0 + after + 0.1 + after) and s.mav.time.elapsed() == 0.0


def test_a_member_this_mav_hears_but_that_has_not_heard_everyone_is_waited_for_and_asked(tmp_path):
    """Routes come up one way at a time: member N - 1 is heard at once but hears this MAV only 5 s
    later. Started without it, it would have skipped the steps flown meanwhile."""
    s = Swarm(small_world(), tmp_path)
    s.net.join(*range(1, N))
    start = s.clock.monotonic()
    for u in range(1, N - 1):
        s.greet(u)
    s.greet(N - 1, missing=[0])
    heard = s.hello(N - 1, at=start + 5).first_ns  # it heard this MAV, the last, 5 s in
    late = Hello(run=RUN, sender=N - 1, first_ns=s.hello(N - 1).first_ns, heard_ns=heard)
    s.net.put(keys.hello(RUN, N - 1), encode(late), at=start + 5.0, sender=N - 1)
    s.mav.start()
    assert s.mav.time.ready_at == pytest.approx(start + 5.0 + start_after_s(N, s.params))
    said = [decode_hello(data) for _, key, data, _ in s.net.published if keys.is_hello(key)]
    asked = [h for h in said if h.ask]
    assert asked and all(h.ask == [N - 1] and h.missing == [] for h in asked)  # it asked the one, again and again
    assert abs(len(asked) - 5.0 / again_s(N, s.params)) <= 1 and said[-1].heard_ns is not None  # every again_s


def test_a_mav_that_never_learns_that_a_member_heard_everyone_does_not_start(tmp_path):
    s = Swarm(small_world(), tmp_path, startup_timeout=5.0)
    s.net.join(*range(1, N))
    for u in range(1, N - 1):
        s.greet(u)
    s.greet(N - 1, missing=[0])
    with pytest.raises(StartupTimeout, match=f"1 of {N} agents not known to have heard every member after 5 s: "
                                             f"\\[{N - 1}\\]"):
        s.mav.start()
