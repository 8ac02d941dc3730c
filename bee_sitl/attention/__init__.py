"""Attention: SHAP explanations of each agent, the paper's finding measured, its figures."""
