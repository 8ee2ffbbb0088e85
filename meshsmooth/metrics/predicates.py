"""Constants of the robust geometric predicates shared by the NumPy code and the kernels."""

__all__ = ["ORIENT_ERRBOUND"]

#: Shewchuk's static error bound of the orientation determinant, in units of its
#: permanent: ``(7 + 56 eps) eps`` with ``eps = 2**-53`` ("Adaptive precision
#: floating-point arithmetic and fast robust geometric predicates", 1997). A sign
#: within it is taken as 0 (coplanar) by both crossing tests.
ORIENT_ERRBOUND = (7.0 + 56.0 * 2.0**-53) * 2.0**-53
