# Plant model (55): y_m/u = K_n / (s (s + c)), no flexible modes.
_target_: nnaug.linear.plant_model
K_n: 13.49
c: 0.1786
