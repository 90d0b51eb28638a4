# A parameters file for --params (see plant/files.py): the Pioneer 3-DX without its laser,
# a longer ICR offset and b1, b2 raised by 20 % (a heavier payload).
set: pioneer3dx_no_laser
x_c: 0.18
beta_scale: 1.2
