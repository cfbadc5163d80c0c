"""The passivity observer/controller (game.passivity): the books, the budget, the reflection
store, and a hand's report."""

from __future__ import annotations

import math
import random

import pytest

from game.passivity import HandPort, PassivityPort


def test_the_controller_keeps_the_output_within_the_budget_when_the_move_is_as_predicted() -> None:
    rng = random.Random(4)
    port = PassivityPort()
    remote = 0.0
    cut = 0
    for k in range(20_000):
        if k % 10 == 0:
            remote += rng.uniform(0.0, 0.002)  # the partner's hand, reported every 10 ms
            port.on_remote_energy(remote - (0.003 if k % 70 == 0 else 0.0))  # some arrive old
        # The delayed terms mostly push the way the box goes (a limit cycle's phase), now and
        # then the box runs into them.
        f = rng.gauss(10.0, 20.0)
        dx = rng.gauss(1e-4, 2e-4)
        scale = port.limit(f, dx)
        assert 0.0 <= scale <= 1.0
        cut += scale < 1.0
        port.book(dx)  # the box moved as predicted
        assert port.e_out <= port.e_remote + port.e_reflected + 1e-12
    assert port.worst_generated_j <= 1e-12
    assert cut > 1000 and port.active_steps == cut  # the budget did bind, often
    assert port.e_dissipated > 0.0


def test_what_the_box_pushed_into_the_terms_may_come_back_out() -> None:
    port = PassivityPort()  # no energy from the partner at all
    # The box pushes into the partner's spring: 0.01 J stored.
    assert port.limit(-10.0, 1e-3) == 1.0
    port.book(1e-3)
    assert port.e_reflected == pytest.approx(0.01)
    # The spring pushes back: up to what was stored, then nothing more.
    assert port.limit(10.0, 5e-4) == 1.0
    port.book(5e-4)
    assert port.limit(10.0, 1e-3) == pytest.approx(0.5)
    port.book(1e-3)
    assert port.budget_j == pytest.approx(0.0, abs=1e-15)
    assert port.limit(10.0, 1e-3) == 0.0
    port.book(1e-3)
    assert port.e_out == pytest.approx(0.01) and port.worst_generated_j == 0.0


def test_an_overdrawn_step_is_booked_and_paid_back_before_the_next_output() -> None:
    port = PassivityPort()
    port.on_remote_energy(0.005)
    assert port.limit(10.0, 4e-4) == 1.0  # 4 mJ predicted, within 5 mJ
    port.book(8e-4)  # the box moved twice as far: 8 mJ delivered, 3 mJ beyond the budget
    assert port.worst_generated_j == pytest.approx(0.003)
    assert port.limit(10.0, 1e-4) == 0.0  # in debt: nothing more until energy comes in
    port.book(1e-4)
    port.on_remote_energy(0.009)  # 4 mJ more: 3 pay the debt, 1 is budget
    assert port.budget_j == pytest.approx(0.001)
    assert port.limit(10.0, 2e-4) == pytest.approx(0.5)


def test_idle_terms_hold_no_force_and_book_nothing() -> None:
    port = PassivityPort()
    port.on_remote_energy(1.0)
    port.limit(10.0, 1e-3)
    port.idle()  # the partner went stale after the controller ran
    port.book(1e-3)
    assert port.e_out == 0.0 and port.e_reflected == 0.0


def test_a_hand_that_is_only_shaken_reports_nothing_and_a_pushing_hand_reports_its_work() -> None:
    shaken = HandPort()
    for k in range(1000):
        # The world drives a relaxed arm back and forth: the arm gives back what it took.
        w_sign = 1.0 if k % 2 else -1.0
        shaken.book(5.0, w_sign * 1e-4)
    assert shaken.input_j == pytest.approx(0.25) and shaken.output_j == pytest.approx(0.25)
    assert shaken.reported_j == 0.0
    pushing = HandPort()
    for _ in range(1000):
        pushing.book(10.0, 1e-4)  # against the task's resistance, steadily
    assert pushing.reported_j == pytest.approx(1.0)
    # Energy handed to the arm is paid from later input first; the report never shrinks.
    pushing.book(10.0, -2e-3)
    pushing.book(10.0, 1e-3)
    assert pushing.reported_j == pytest.approx(1.0) and pushing.debt_j == pytest.approx(0.01)
    pushing.book(10.0, 2e-3)
    assert pushing.reported_j == pytest.approx(1.01) and pushing.debt_j == 0.0


def test_the_tank_holds_no_more_than_its_cap_and_forfeits_the_rest() -> None:
    port = PassivityPort(tank_cap_j=0.2)
    port.on_remote_energy(1.0)  # a second of steady pushing arrives in one report
    assert port.budget_j == pytest.approx(0.2) and port.e_forfeit == pytest.approx(0.8)
    # A step that would deliver 0.5 J gets what the tank holds.
    assert port.limit(10.0, 0.05) == pytest.approx(0.4)
    port.book(0.05)
    assert port.budget_j == pytest.approx(0.0, abs=1e-12)
    # The forfeited energy never comes back: the next report counts only what is new.
    port.on_remote_energy(1.1)
    assert port.budget_j == pytest.approx(0.1)
    # What the box pushes into the terms fills the tank up to the cap, and no further.
    port.limit(-10.0, 0.03)
    port.book(0.03)  # 0.3 J reflected
    assert port.budget_j == pytest.approx(0.2)
    assert port.e_out <= port.e_remote + port.e_reflected - port.e_forfeit + 1e-12


def test_without_a_cap_the_books_are_the_plain_energy_reflection_ones() -> None:
    port = PassivityPort(tank_cap_j=math.inf)
    port.on_remote_energy(1.0)
    assert port.budget_j == 1.0 and port.e_forfeit == 0.0
    assert port.limit(10.0, 0.05) == 1.0
