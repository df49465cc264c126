model NonAffine "z appears cubically in its own equation"
  Real x(start = 1, fixed = true);
  Real zCubic;
equation
  der(x) = -zCubic;
  zCubic^3 + zCubic = x;
end NonAffine;
