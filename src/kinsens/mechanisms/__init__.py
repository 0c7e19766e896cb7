"""Registry of mechanisms: the CLI and the study loader both read it."""

from .base import MODELS, ErrorSource, Mechanism, UnreachableError, check_model
from .par2 import PAR2
from .serial_dh import SerialDH
from .vector_chain import VectorChain

MECHANISMS: dict[str, type[Mechanism]] = {
    "par2": PAR2,
    "vector-chain": VectorChain,
    "serial-dh": SerialDH,
}

__all__ = ["MECHANISMS", "MODELS", "ErrorSource", "Mechanism", "UnreachableError", "check_model", "PAR2", "SerialDH", "VectorChain"]
