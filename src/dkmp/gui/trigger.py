"""The confirm of the surgeon's screen: a button on the page, held by one browser tab.

:class:`GuiTrigger` is the GUI button of :mod:`dkmp.robot.control.trigger`: the executor arms it
when a prediction is ready, **Confirm** confirms, **Stop** stops.  It belongs to the tab that
controls the surgery: a press from another tab is refused, and when the controlling tab goes
away (closed, reloaded, network lost) the trigger stops — a retraction in motion ends at once
with ``operator_stop`` in a safe hold (the robot keeps its position and the tissue its
tension), one that waits for its confirm ends with ``not_confirmed`` and nothing moves.  A page
cannot be held down like a pedal, so this is the toggle kind of confirm, with the tab's
connection as its dead-man switch.

One trigger serves one plan: once stopped it stays stopped, even when the executor arms it
afterwards (a plan withdrawn before the executor got to it must never wait for a confirm).
Every stop names its cause (:data:`dkmp.robot.control.trigger.STOP_CAUSES`: the Stop button, a
stop key, the tab closed or reloaded, control passed, the plan withdrawn, the server
interrupted), and the outcome record carries it.
"""

from __future__ import annotations

from collections.abc import Callable

from dkmp.errors import InputError
from dkmp.robot.control.trigger import Trigger, TriggerState


class GuiTrigger(Trigger):
    """Confirm and stop buttons of one controlling browser tab.

    Parameters
    ----------
    owner : int
        Id of the tab (viser client) that controls; only it can confirm.
    on_change : callable, optional
        Called with the new :class:`TriggerState` after every change (arming included), in the
        thread that made it: the page enables and disables its buttons from it.
    """

    how_to_confirm = "press Confirm on the surgeon's screen"

    def __init__(self, owner: int, on_change: Callable[[TriggerState], None] | None = None) -> None:
        super().__init__()
        self.owner = int(owner)
        self._was_armed = False
        self._on_change = on_change

    def _notify_change(self) -> None:
        if self._on_change is not None:
            self._on_change(self.state())

    def arm(self) -> None:
        """Wait for the confirm — unless this trigger was stopped already (then it stays so)."""
        with self._changed:
            if self._cause is None:
                self._state = TriggerState.WAITING
                self._was_armed = True
            self._changed.notify_all()
        self._notify_change()

    def _set(self, state: TriggerState) -> None:
        super()._set(state)
        self._notify_change()

    @property
    def armed(self) -> bool:
        """Waiting for the confirm (the executor armed it and nothing moved yet)."""
        with self._changed:
            return self._was_armed and self._state is TriggerState.WAITING

    def confirm(self, client: int) -> None:
        """The Confirm button of tab ``client``.

        Raises
        ------
        InputError
            ``client`` does not control the surgery, or the trigger is not armed (a confirm
            before the executor arms it would not count).
        """
        if int(client) != self.owner:
            raise InputError(
                f"confirm: tab {client} is watching; only the controlling tab {self.owner} "
                "can confirm"
            )
        if not self.armed:
            raise InputError(f"confirm: the robot is not armed (trigger {self.state().value})")
        self._set(TriggerState.CONFIRMED)

    def stop(self, cause: str, detail: str = "") -> None:
        """Stop for ``cause`` (a key of :data:`STOP_CAUSES`; any tab may stop: stopping is
        always safe).  The first cause is kept, even before the executor arms it."""
        self._stop(cause, detail)

    def client_gone(self, client: int) -> bool:
        """Tab ``client`` disconnected: stops if it was the owner; True when it stopped.
        Recorded as closed; :meth:`reloaded` corrects that when the same tab comes back."""
        if int(client) != self.owner:
            return False
        self.stop("tab_closed")
        return True

    def reloaded(self) -> bool:
        """The owner's tab came back after its disconnect (a reload, not a close): the cause
        becomes ``tab_reloaded``; True when it was ``tab_closed``."""
        with self._changed:
            if self._cause != "tab_closed":
                return False
            self._cause = "tab_reloaded"
            return True
