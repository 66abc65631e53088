"""The names of MCDS-VSS's learnable modules, as the paper's appendix tables list them.

Recipes name them in a stage's ``trainable`` list, ``filterkit summary`` counts their parameters, and checkpoints
are compared module by module under these names.
"""

PAPER_MODULES = (
    "image_encoder",
    "motion_encoder",
    "motion_update",
    "ego_motion_decoder",
    "depth_decoder",
    "residual_flow_decoder",
    "feature_fusion",
    "segmentation_decoder",
)
