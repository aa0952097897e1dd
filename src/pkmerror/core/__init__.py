"""The engine: SE(3) algebra (``screw``), the frozen mechanism (``model``), the compiled and
generated kernels (``kernels``), kinematics, the error model, joint limits, the tool point
and the execution of pose functions. Imports nothing above it."""
