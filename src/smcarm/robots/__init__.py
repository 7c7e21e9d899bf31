"""URDF files shipped with smcarm (the paper's arm, ``planar2r.urdf``)."""
