name: shot
params:
  radius_rel: 0.10   # support radius / sqrt(surface area); 6% is not repeatable under remeshing (see kneefm.descriptors.neighbourhoods)
