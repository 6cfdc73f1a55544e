"""rmpc: Model Predictive Control experiments for a self-driving car's front steering."""

__version__ = "0.1.0"
