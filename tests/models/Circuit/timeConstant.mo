within Circuit;
function timeConstant "R*C, computed in an algorithm section"
  input Real R;
  input Real C;
  output Real tau;
protected
  Real tmp;
algorithm
  tmp := R;
  tau := tmp*C;
end timeConstant;
