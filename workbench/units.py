"""Unit constants. Geometry and images are in millimetres; the FE core and acoustics compute in SI.

Multiply a value in the named unit by the constant to get SI: ``length_m = length_mm * MM``.
"""

MM = 1e-3  #: metres per millimetre
CM = 1e-2  #: metres per centimetre
CM2 = 1e-4  #: square metres per square centimetre
KPA = 1e3  #: pascals per kilopascal
G_PER_CM3 = 1e3  #: (kg/m^3) per (g/cm^3)
