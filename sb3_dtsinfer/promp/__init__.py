from sb3_dtsinfer.promp.promp import ProMP

__all__ = ["ProMP"]
