within Circuit.Interfaces;
connector Pin "Electrical pin"
  Real v "Potential in V";
  flow Real i "Current into the pin in A";
end Pin;
