model AliasStart "start written on a scaled copy of the state: carried over to the state"
  Real pos_mm(start = 5, fixed = true) "Position in mm";
  output Real pos "Position in m, the state";
equation
  pos_mm = 1000*pos;
  der(pos) = -pos;
end AliasStart;
