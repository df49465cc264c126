within Circuit.Components;
model Ground "Zero potential"
  Circuit.Interfaces.Pin p;
equation
  p.v = 0;
end Ground;
