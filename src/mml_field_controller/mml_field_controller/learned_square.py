"""The learning environment's example law, trained by tools/train_cma.py
(CMA-ES on a linear law, policy.linear_action) from all weights 0: it
completes the square.  Load it in the rig with
``law:=python:mml_field_controller.learned_square.policy``.

Generated: do not edit by hand (python tools/train_cma.py --write).
"""

# training: --generations 12 --jobs 2 --write
# return before (weights 0): -24.8
# generation, best return, mean return, completed/population:
#     1      -12.3      -85.5    0/12
#     2      264.1      -66.7    1/12
#     3        5.5      -93.4    0/12
#     4       36.3      -52.6    1/12
#     5      -14.1      -83.6    0/12
#     6      106.7      -57.7    0/12
#     7       77.4      -41.7    1/12
#     8      238.6      -18.8    1/12
#     9      306.1       14.7    2/12
#    10      126.8      -17.8    1/12
#    11      422.8       34.8    2/12
#    12      321.9       56.6    2/12
# the best law's episodes:
#   square #0: return 422.8, reached 4/4 in 64.3 s

from .policy import linear_action

WEIGHTS = [0.059716, 0.465165, -0.377287, -0.066811, -0.293623, 0.230068, 0.812774, 0.002249, -0.175596, -0.041689, -0.517634, 0.274069, 0.154005]


def policy(obs) -> float:
    """The trained law: an action in [-1, 1] for policy.LawView's observation."""
    return linear_action(WEIGHTS, obs)
