within InjectionMoulding;
package Moulds "Injection units with the parameter sets of particular moulds"
  annotation(Documentation(info="<html>
<p>Each model extends <code>InjectionUnit</code> with a modifier of its
<code>mould</code>; the same values are in campaigns/moulds/*.yaml (a test
checks that they agree).</p>
</html>"));
end Moulds;
