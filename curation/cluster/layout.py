"""The state vector's layout (SPEC §3), named once for the distance, the summary and the numba
kernels."""

#: 12 future points (x, y) in columns 0..23, then the weighted scalars
N_POINTS = 12
N_SCALARS = 3
A_COL = 2 * N_POINTS        # k_a · a (column 24)
V_COL = A_COL + 1           # k_v · v
H_COL = A_COL + 2           # k_h · h
DIM = 2 * N_POINTS + N_SCALARS  # 27
#: a blob's spreads: one isotropic variance per future point, one variance per scalar (15)
N_SPREAD = N_POINTS + N_SCALARS
