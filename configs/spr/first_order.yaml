# SPR filter T^-1(s) = 1/(s + 1) (eq. 58); T is the polynomial's coefficients, highest power first.
_target_: nnaug.linear.spr_filter
T: [1.0, 1.0]
