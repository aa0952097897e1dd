%
(fivebar: one long G1 block across W at y = 450 mm; docs/toolpath.md)
G21 G90
N10 G0 X-100 Y450
N20 G1 X100 Y450 F500
%
