# Gradient law with a smooth (Pomet-Praly) projection; |W| <= w_max at every sample, exactly.
_target_: nnaug.update_laws.Projection
gamma: 100.0
gamma_v: null
w_max: 1.0           # bound on |W|
v_max: null          # bound on |V| (shl); null: same as w_max
epsilon: 0.1         # the projection acts for |W| in [w_max / sqrt(1 + epsilon), w_max]
