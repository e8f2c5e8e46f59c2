"""Sample times from the 10 kHz grid index: the same float for an instant however a run is cut into blocks."""
from bee_common.timegrid import block_grid, sample_time

DT = 1e-4


def test_same_instant_same_float_whatever_the_block():
    for w in (20, 40):
        for big_block in range(0, 200, 2):
            t0 = (big_block * w * 100_000) * 1e-9     # block start from integer ns, as the nodes do
            k0, r0 = block_grid(t0, DT)
            assert r0 == 0.0
            # sample j of this block == sample 0 of a block starting j samples later
            for j in (1, 19, 20, 39):
                k1, r1 = block_grid((int(round(t0 * 1e9)) + j * 100_000) * 1e-9, DT)
                assert sample_time(k0, r0, j, DT) == sample_time(k1, r1, 0, DT)


def test_naive_sum_would_differ():
    # the reason for the grid index: t0 + j dt is not always the float of the same instant
    diffs = 0
    for b in range(1, 500):
        t0 = b * 20 * DT
        diffs += (t0 + 20 * DT) != ((b + 1) * 20 * DT)
    assert diffs > 0


def test_off_grid_stamps_keep_their_offset():
    t0 = 1797150410.7182829            # a real-time system-clock stamp, not on the 100 us grid
    k0, r0 = block_grid(t0, DT)
    assert r0 != 0.0
    assert abs(sample_time(k0, r0, 0, DT) - t0) < 1e-6
    assert abs(sample_time(k0, r0, 3, DT) - (t0 + 3 * DT)) < 1e-6
