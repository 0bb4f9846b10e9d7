# Error compensator (58): nu_dc = 427 (s + 3.44)/(s + 42.6) ytilde, y_ad = 40 (s + 5)/(s + 42.6) ytilde.
_target_: nnaug.linear.error_compensator
num_dc: [427.0, 1468.88]
num_ad: [40.0, 200.0]
den: [1.0, 42.6]
