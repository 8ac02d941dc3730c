"""Attention: SHAP per agent (engine, agents), the finding (finding), figures, `analyse` command."""
