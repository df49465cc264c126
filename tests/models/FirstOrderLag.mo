model FirstOrderLag "First-order lag T*der(y) + y = K*u"
  parameter Real K = 2.0 "Static gain";
  parameter Real T = 0.5 "Time constant in s";
  input Real u "Input";
  output Real y(start = 0.25, fixed = true) "Output, also the state";
equation
  der(y) = (K*u - y)/T;
end FirstOrderLag;
