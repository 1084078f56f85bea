"""World predictors behind one interface: newest command in, next frame + 8 torques out."""

from hw_core.predictors.base import Predictor, PredictorError, StepOutput, make_predictor

__all__ = ["Predictor", "PredictorError", "StepOutput", "make_predictor"]
