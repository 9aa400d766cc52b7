"""Reading structural models and matrices from files."""
from .matrices import MatrixReadError, read_matrix
from .model_file import ModelFileError, load_model

__all__ = ["MatrixReadError", "ModelFileError", "load_model", "read_matrix"]
