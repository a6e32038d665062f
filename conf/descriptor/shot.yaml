name: shot
params:
  radius_rel: 0.06   # support radius as a fraction of sqrt(surface area)
