"""Where a labelled transition came from, stored as an integer ``"source"`` entry."""

#: The expert drove (plain demonstrations, DART's noisy expert, beta = 1 rounds).
DEMONSTRATION = 0
#: A mixture of expert and learner drove and the expert labelled (DAgger rounds).
ROLLOUT = 1
#: A perturbed state near a demonstration, labelled by the expert (corrective BC).
CORRECTIVE = 2
#: The expert took over from the learner (expert-gated DAgger).
TAKEOVER = 3

#: code -> name, for logs and metadata.
SOURCE_NAMES = {DEMONSTRATION: "demonstration", ROLLOUT: "rollout", CORRECTIVE: "corrective",
                TAKEOVER: "takeover"}

__all__ = ["CORRECTIVE", "DEMONSTRATION", "ROLLOUT", "SOURCE_NAMES", "TAKEOVER"]
