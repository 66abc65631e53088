"""The recipes that come with filterkit, installed as the package ``filterkit_recipes`` so that ``filterkit
reproduce`` finds them in any install: ``synthetic/`` (the main job and its ablations, CPU-sized) and
``cityscapes/`` (the paper's models)."""
