within Circuit.Interfaces;
partial model OnePort "Two pins, one current"
  Real v "Voltage drop p.v - n.v in V";
  Real i "Current from p to n in A";
  Pin p;
  Pin n;
equation
  v = p.v - n.v;
  0 = p.i + n.i;
  i = p.i;
end OnePort;
