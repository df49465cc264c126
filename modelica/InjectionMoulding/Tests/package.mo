within InjectionMoulding;
package Tests "Benches that simulate without external inputs, for an independent reading by rumoca"
end Tests;
