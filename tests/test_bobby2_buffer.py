"""The exemplar buffer on its own: pinning, a real FIFO shift, masks, cadence and reset."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tracker.bobby2.buffer import BufferError, ExemplarBuffer

SHAPE = (2, 3, 3)


def feat(v: float) -> np.ndarray:
    return np.full((1, *SHAPE), v, np.float32)


def slot_values(buf: ExemplarBuffer) -> list[float]:
    return [float(buf.zbuf[0, k, 0, 0, 0]) for k in range(buf.beta)]


def test_reset_pins_the_init_exemplar_and_empties_the_rest():
    buf = ExemplarBuffer(4, SHAPE)
    buf.reset(feat(7))
    assert slot_values(buf) == [7, 0, 0, 0]
    assert buf.zmask.tolist() == [[1, 0, 0, 0]]
    assert buf.zbuf.dtype == np.float32 and buf.zbuf.shape == (1, 4, *SHAPE)


def test_push_is_a_real_fifo_behind_the_pinned_slot():
    buf = ExemplarBuffer(4, SHAPE)
    buf.reset(feat(1))
    history = []
    for v in (2, 3, 4, 5, 6):
        buf.push(feat(v))
        history.append(slot_values(buf))
    assert history == [
        [1, 2, 0, 0],
        [1, 3, 2, 0],
        [1, 4, 3, 2],
        [1, 5, 4, 3],  # the oldest refresh (2) fell out; slot 0 never moves
        [1, 6, 5, 4],
    ]
    assert buf.zmask.tolist() == [[1, 1, 1, 1]]
    assert buf.refresh_count == 5


def test_arrays_are_reused_not_reallocated():
    buf = ExemplarBuffer(4, SHAPE)
    zbuf, zmask = buf.zbuf, buf.zmask
    buf.reset(feat(1))
    buf.push(feat(2))
    buf.reset(feat(3))
    assert buf.zbuf is zbuf and buf.zmask is zmask


def test_reset_clears_a_used_buffer_and_its_counters():
    buf = ExemplarBuffer(4, SHAPE, xi=2)
    buf.reset(feat(1))
    for v in (2, 3, 4):
        buf.push(feat(v))
    buf.tick()
    buf.reset(feat(9))
    assert slot_values(buf) == [9, 0, 0, 0]
    assert buf.filled == 1 and buf.refresh_count == 0 and buf.frames_since_refresh == 0
    assert not buf.refresh_due()


def test_cadence_waits_xi_ticks_and_stays_due_until_a_push():
    buf = ExemplarBuffer(4, SHAPE, xi=3)
    buf.reset(feat(1))
    due = []
    for _ in range(5):
        buf.tick()
        due.append(buf.refresh_due())
    assert due == [False, False, True, True, True]
    buf.push(feat(2))
    assert not buf.refresh_due() and buf.frames_since_refresh == 0


def test_no_refresh_when_xi_is_zero_or_one_slot():
    off = ExemplarBuffer(4, SHAPE, xi=0)
    off.reset(feat(1))
    for _ in range(50):
        off.tick()
    assert not off.refresh_due()
    single = ExemplarBuffer(1, SHAPE, xi=1)
    single.reset(feat(1))
    single.tick()
    assert not single.refresh_due()
    single.push(feat(2))
    assert slot_values(single) == [1]


def test_active_slots_limit_the_fifo():
    buf = ExemplarBuffer(4, SHAPE, active=3)
    buf.reset(feat(1))
    for v in (2, 3, 4):
        buf.push(feat(v))
    assert slot_values(buf) == [1, 4, 3, 0]
    assert buf.zmask.tolist() == [[1, 1, 1, 0]]


def test_two_pinned_slots_weigh_the_init_exemplar_half_and_refreshes_rotate_behind_them():
    buf = ExemplarBuffer(4, SHAPE, xi=1, pinned=2)
    buf.reset(feat(1))
    assert slot_values(buf) == [1, 1, 0, 0] and buf.filled == 2
    history = []
    for v in (2, 3, 4):
        buf.push(feat(v))
        history.append(slot_values(buf))
    assert history == [[1, 1, 2, 0], [1, 1, 3, 2], [1, 1, 4, 3]]
    assert buf.zmask.tolist() == [[1, 1, 1, 1]]
    # every slot pinned: nothing to refresh
    full = ExemplarBuffer(2, SHAPE, xi=1, pinned=2)
    full.reset(feat(5))
    full.tick()
    assert not full.refresh_due()
    full.push(feat(6))
    assert slot_values(full) == [5, 5]
    with pytest.raises(BufferError, match="pinned"):
        ExemplarBuffer(4, SHAPE, active=2, pinned=3)
    with pytest.raises(BufferError, match="pinned"):
        ExemplarBuffer(4, SHAPE, pinned=0)


def test_set_slot_for_experiments():
    buf = ExemplarBuffer(4, SHAPE)
    buf.reset(feat(1))
    buf.set_slot(3, feat(-1))
    assert slot_values(buf) == [1, 0, 0, -1] and buf.zmask.tolist() == [[1, 0, 0, 1]]
    with pytest.raises(BufferError, match="slot 4"):
        buf.set_slot(4, feat(0))


def test_bad_shapes_and_order_are_errors():
    with pytest.raises(BufferError, match="at least one slot"):
        ExemplarBuffer(0, SHAPE)
    with pytest.raises(BufferError, match="active"):
        ExemplarBuffer(2, SHAPE, active=3)
    buf = ExemplarBuffer(4, SHAPE)
    with pytest.raises(BufferError, match="before reset"):
        buf.push(feat(1))
    with pytest.raises(BufferError, match=r"\(2, 2, 3\) does not match"):
        buf.reset(np.zeros((2, 2, 3), np.float32))


@given(st.integers(1, 6), st.lists(st.floats(-100, 100, allow_nan=False, width=32), max_size=20))
def test_fifo_property(beta, values):
    """After any pushes: slot 0 is the init exemplar, slots 1.. hold the newest refreshes newest-first."""
    buf = ExemplarBuffer(beta, SHAPE)
    buf.reset(feat(1000))
    for v in values:
        buf.push(feat(v))
    expected = [1000.0, *list(reversed(values))[: beta - 1]]
    filled = len(expected)
    assert slot_values(buf)[:filled] == pytest.approx(expected)
    assert buf.zmask[0].tolist() == [1.0] * filled + [0.0] * (beta - filled)
    assert np.all(buf.zbuf[0, filled:] == 0)
