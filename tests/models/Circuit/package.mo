package Circuit "RC test package: nested sub-packages, extends with modifiers, flow connectors, if-expression, user function"
end Circuit;
