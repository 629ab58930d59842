"""What a proposal decides for whoever uses it: which landmarks are taken as proposed, which are
the surgeon's to click, and when the proposal -- with the surgeon's clicks, if any -- cannot be
predicted with.

``dkmp predict --propose``, the surgeon's screen and the simulated surgeries of ``dkmp trial``
follow the same rule, :func:`decide`:

* a landmark without a proposed position, or with a confidence below the proposal's threshold,
  is left to the surgeon (:meth:`~dkmp.perception.proposal.types.Proposal.low_confidence`);
  the others are taken as proposed;
* the set is refused while a landmark left to the surgeon has not been clicked: always when it
  has no position, and when it is only uncertain unless the caller accepts low confidence (its
  proposed position is then used);
* and it is refused when the five, proposed and clicked, are not valid landmarks
  (:func:`dkmp.landmarks.validate_landmarks`).

What a refusal leads to is the caller's: ``dkmp predict`` exits with 3, the screen leaves the
landmarks to the surgeon, the simulated surgeon clicks all five anew.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from dkmp.errors import InputError
from dkmp.landmarks import LANDMARK_NAMES, Landmarks
from dkmp.perception.proposal.types import Proposal

#: Why a set is refused (:attr:`Decision.cause`), in the order :func:`decide` checks them.
CAUSES: tuple[str, ...] = ("no position", "low confidence", "invalid")


@dataclass(frozen=True, eq=False)
class Decision:
    """What :func:`decide` decided for one proposal and the surgeon's clicks.

    Attributes
    ----------
    proposed : tuple of str
        The landmarks the set takes from the proposal (not clicked, and confident or accepted
        with low confidence), in the order of :data:`dkmp.landmarks.LANDMARK_NAMES`.
    left : tuple of str
        The landmarks the proposal leaves to the surgeon, clicked since or not
        (:meth:`~dkmp.perception.proposal.types.Proposal.low_confidence`).
    refusal : str or None
        Why the set cannot be predicted with, in words; None when it can.
    cause : str or None
        Which check refused it, one of :data:`CAUSES`; None when it was not refused.
    landmarks : Landmarks or None
        The five to predict with (proposed and clicked), validated; None when refused.
    """

    proposed: tuple[str, ...]
    left: tuple[str, ...]
    refusal: str | None = None
    cause: str | None = None
    landmarks: Landmarks | None = None

    @property
    def refused(self) -> bool:
        """Whether the set cannot be predicted with."""
        return self.refusal is not None


def decide(
    proposal: Proposal,
    clicked: Mapping[str, Sequence[float]] | None = None,
    *,
    accept_low_confidence: bool = False,
) -> Decision:
    """Which landmarks of ``proposal`` are used, which are the surgeon's, and whether the set
    can be predicted with (the rule in the module docstring).

    Parameters
    ----------
    proposal : Proposal
    clicked : mapping of str to 3 floats, optional
        Landmarks the surgeon clicked, by name (m, scene frame); they replace the proposed
        positions.
    accept_low_confidence : bool
        Use the proposed position of a landmark below the threshold that was not clicked
        (one without a position still refuses the set).

    Returns
    -------
    Decision

    Raises
    ------
    InputError
        ``clicked`` names an unknown landmark.
    """
    clicked = {} if clicked is None else dict(clicked)
    unknown = [n for n in clicked if n not in LANDMARK_NAMES]
    if unknown:
        raise InputError(
            f"clicked: unknown landmark {unknown[0]!r}; expected {', '.join(LANDMARK_NAMES)}"
        )
    left = tuple(proposal.low_confidence())
    unclicked = [n for n in left if n not in clicked]
    missing = [n for n in unclicked if proposal[n].position is None]
    proposed = tuple(
        n
        for n in LANDMARK_NAMES
        if n not in clicked and (n not in left or (accept_low_confidence and n not in missing))
    )
    if missing:
        return Decision(
            proposed, left, f"no position proposed for {', '.join(missing)}", "no position"
        )
    if unclicked and not accept_low_confidence:
        reason = f"confidence below {proposal.threshold:.2f} for {', '.join(unclicked)}"
        return Decision(proposed, left, reason, "low confidence")
    try:
        landmarks = Landmarks.from_array(proposal.with_positions(clicked))
    except InputError as exc:
        return Decision(proposed, left, f"the proposed landmarks are not valid ({exc})", "invalid")
    return Decision(proposed, left, landmarks=landmarks)
