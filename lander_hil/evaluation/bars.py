"""The robustness issue's acceptance bars for a shipped policy: one source for the judging script,
the paired comparison and the training recipe's checkpoint selection default.

A recipe may select with a stricter or looser cell limit (its ``selection:`` block); these are the
figures a policy is judged by, with runtime assurance off.
"""

#: Nominal drone, each of the four scenarios: the fraction of trials that must land.
MIN_NOMINAL_SUCCESS = 0.995
#: Robustness grid, each hovering cell (drone variant x scenario): the fraction that must land.
MIN_CELL_SUCCESS = 0.98
#: Robustness grid, each hovering cell: the largest mean landing precision allowed (m).
MAX_CELL_PRECISION_M = 0.05
