"""The stall benchmark's loss count (the benchmark itself prints figures and is run by hand)."""

from arash_control.session.tools.stall_benchmark import losses


def test_losses_counts_gaps_from_the_first_received_to_the_last_published():
    # writer numbers start at 1; 1-2 precede the subscription, 6-7 and 10 are lost
    assert losses([3, 4, 5, 8, 9], published=10) == (3, 2)
    assert losses([1, 2, 3], published=3) == (0, 0)
    assert losses([2, 2, 1, 3], published=3) == (0, 0)  # duplicates and order do not matter


def test_losses_of_a_reader_that_got_nothing_is_everything():
    assert losses([], published=7) == (7, 7)
