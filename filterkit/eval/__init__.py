"""``filterkit eval``: the paper's measures of trained filters on the evaluation sequences of a split."""

from filterkit.eval.report import SUMMARY_COLUMNS, markdown_table, summary
from filterkit.eval.run import evaluate, model_names

__all__ = ["SUMMARY_COLUMNS", "evaluate", "markdown_table", "model_names", "summary"]
