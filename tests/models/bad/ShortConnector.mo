model ShortConnector "short-class connectors in connect(): pymoca cannot connect them"
  connector RealIn = input Real;
  connector RealOut = output Real;
  block Gain
    RealIn u;
    RealOut y;
  equation
    y = 2*u;
  end Gain;
  Gain g1;
  Gain g2;
  Real x(start = 1, fixed = true);
equation
  g1.u = x;
  connect(g1.y, g2.u);
  der(x) = -g2.y;
end ShortConnector;
